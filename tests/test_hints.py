"""Every ``--flag`` and ``section.key`` a message of the library names exists.

The messages are the string literals (f-strings included, docstrings excluded) of dsreplay/
and cli/; a flag must be an option of some ``dsreplay`` command (or of a ``python -m
dsreplay.aot`` tool's parser), a key a field of the config
schema (dsreplay/fitting/config.py and the dataclasses it builds).
"""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import typer

from dsreplay.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
FLAG = re.compile(r"(?<![\w-])--([a-z][a-z0-9-]*[a-z0-9])")
KEY = re.compile(r"(?<![\w.])(streams|task|adaptation|velocity|analysis)\.([a-z_]+)\b")
NOT_KEYS = {
    "streams.parquet",  # an output file
    "streams.rejected",  # a key of results.json, not of the config
}
# Named in messages but not (yet) keys of the schema; each is reported to its module's owner.
# Remove an entry once the key exists or the message changes: the test then guards it again.
PENDING = {
    "task.cycle",  # ds/base.py: the mode cycle of a registered Task, not a [task] key
}


def _messages() -> list[tuple[str, int, str]]:
    out = []
    files = sorted((ROOT / "dsreplay").rglob("*.py"))
    for f in files:
        tree = ast.parse(f.read_text(encoding="utf-8"))
        docs = set()
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef
                           | ast.AsyncFunctionDef) and body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)):
                docs.add(id(body[0].value))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and id(node) not in docs):
                out.append((str(f.relative_to(ROOT)), node.lineno, node.value))
    return out


def _cli_options() -> set[str]:
    group = typer.main.get_command(app)
    names: set[str] = set()
    for cmd in [group, *group.commands.values()]:  # type: ignore[attr-defined]
        for p in cmd.params:
            names.update(o for o in p.opts if o.startswith("--"))
    return names


def _config_keys() -> set[str]:
    from dsreplay.adaptation.hyper import Hyperparameters
    from dsreplay.analysis.analyze import AnalysisConfig
    from dsreplay.fitting.config import TASK_KEYS, StreamsSection
    from dsreplay.velocity.config import VelocityConfig

    keys = {f"task.{k}" for k in TASK_KEYS}
    for sec, cls in (("streams", StreamsSection), ("adaptation", Hyperparameters),
                     ("analysis", AnalysisConfig), ("velocity", VelocityConfig)):
        keys.update(f"{sec}.{f.name}" for f in dataclasses.fields(cls))
    return keys


def _tool_options() -> set[str]:
    """The options of the library's own argparse tools (``python -m dsreplay.aot ...``):
    the ``--flag`` literals of their ``add_argument`` calls."""
    names: set[str] = set()
    for f in sorted((ROOT / "dsreplay").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr == "add_argument"):
                names.update(a.value for a in node.args if isinstance(a, ast.Constant)
                             and isinstance(a.value, str) and a.value.startswith("--"))
    return names


def test_every_flag_named_in_a_message_exists() -> None:
    options = _cli_options() | _tool_options()
    assert {"--force", "--write"} <= _tool_options()
    assert {"--pose-field", "--wrench-field", "--pose-frame", "--base-frame"} <= options
    bad = [f"{f}:{line}: --{m}" for f, line, text in _messages() for m in FLAG.findall(text)
           if f"--{m}" not in options]
    assert not bad, "messages name flags that no command has:\n" + "\n".join(bad)


def test_every_config_key_named_in_a_message_exists() -> None:
    keys = _config_keys()
    assert {"streams.wrench_bias", "streams.pose_frame", "adaptation.force_threshold"} <= keys
    bad = []
    for f, line, text in _messages():
        for sec, key in KEY.findall(text):
            name = f"{sec}.{key}"
            if name not in keys and name not in NOT_KEYS | PENDING:
                bad.append(f"{f}:{line}: {name}")
    assert not bad, "messages name config keys that do not exist:\n" + "\n".join(bad)


def test_fit_help_shows_the_stream_flags() -> None:
    from typer.testing import CliRunner

    r = CliRunner().invoke(app, ["fit", "--help"], env={"COLUMNS": "200"})
    for flag in ("--pose-field", "--twist-field", "--wrench-field", "--pose-frame",
                 "--base-frame", "--child-frame"):
        assert flag in r.output
    r = CliRunner().invoke(app, ["inspect", "--help"], env={"COLUMNS": "200"})
    assert "--set" in r.output and "--pose-frame" in r.output
