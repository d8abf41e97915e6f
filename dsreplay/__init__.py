"""dsreplay: offline replay and analysis of human-guided DS adaptation.

Implements the method of "From Human Physical Interaction To Online Motion Adaptation Using
Parameterized Dynamical Systems": a robot follows a parameterized dynamical system
f(x; theta) and adapts theta by gradient descent on the velocity tracking error (Eqs. 4-7).

Layers, each importing only those before it::

    readers -> streams -> velocity -> ds -> adaptation -> analysis -> sim -> outputs
"""

__version__ = "0.1.0"
