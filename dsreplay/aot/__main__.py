"""``python -m dsreplay.aot build [--force] [-q]`` (compile the kernels ahead of time, a no-op
when current), ``python -m dsreplay.aot status`` (whether a fit would use them) and
``python -m dsreplay.aot harvest LOG ... [--write] [-- FIT OPTIONS]`` (the signatures to
compile, from fits of the logs: :mod:`dsreplay.aot.harvest`)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dsreplay.aot", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="compile the kernels' extension (no-op when current)")
    b.add_argument("--force", action="store_true", help="compile even when current")
    b.add_argument("-q", "--quiet", action="store_true", help="print only failures")
    sub.add_parser("status", help="whether the current extension is there and used")
    h = sub.add_parser("harvest", help="the signatures the fits of some logs call the kernels "
                                       "with, merged with those listed (numba's JIT path)")
    h.add_argument("logs", nargs="+", help="logs to fit (options for `dsreplay fit` after --)")
    h.add_argument("--write", action="store_true",
                   help="write dsreplay/aot/signatures.py (then build again)")
    c = sub.add_parser("_compile")  # the build's child process
    c.add_argument("outdir")
    c.add_argument("stamp")
    argv = sys.argv[1:] if argv is None else argv
    fit_args = argv[argv.index("--") + 1:] if "--" in argv else []
    args = ap.parse_args(argv[: len(argv) - len(fit_args) - (1 if fit_args else 0)])
    from dsreplay.aot import build as aot_build

    if args.command == "_compile":
        aot_build.compile_extension(args.outdir, args.stamp)
        return 0
    if args.command == "harvest":
        from dsreplay.aot import harvest

        text = harvest.render(harvest.merged(harvest.harvest(args.logs, fit_args)))
        if args.write:
            from dsreplay.aot import PACKAGE_DIR

            (PACKAGE_DIR / "signatures.py").write_text(text)
        else:
            sys.stdout.write(text)
        return 0
    if args.command == "status":
        from dsreplay import aot

        path = aot_build.current()
        used = aot.enabled()
        print(f"stamp {aot.stamp()[:16]}: "
              + (f"built ({path}), " if path else "not built, ")
              + ("used" if used else f"not used ({aot.ENV}=0)" if path else "JIT path"))
        return 0
    # a missing compiler or pycc: the kernels stay on the JIT path, which is no error
    aot_build.build(force=args.force, quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
