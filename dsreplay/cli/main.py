"""``dsreplay``: fit, inspect, simulate, sweep, report, view."""

from __future__ import annotations

import errno
import functools
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from dsreplay.errors import DsreplayError
from dsreplay.outputs.atomic import OutputFolder

app = typer.Typer(add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,  # plain help: rich costs 0.2 s of every --help
                  help="Replay and analyse physical-interaction adaptation of parameterized "
                       "dynamical systems on recorded logs.")

F = TypeVar("F", bound=Callable[..., Any])


def _plain_value(param: Any, ctx: Any, value: Any) -> tuple[bool, Any]:
    """``(True, v)``: ``v`` is what typer's coercion gives ``value`` of ``param``, found
    without it (no pydantic); ``(False, None)``: typer's own coercion is needed.

    typer (0.2x) builds a pydantic TypeAdapter per parameter when the command line is parsed,
    for options given or not: pydantic's import and 20-odd adapters cost every ``dsreplay
    fit`` 0.1-0.15 s before any work. The values taken here are those its adapters pass
    through or build without a choice: None (no value: ``()`` for a multi-value parameter,
    typer's own first step), a ``str`` for ``str``, an ``int`` for ``int`` (no bounds), a
    ``str`` that ``Path`` keeps as it is for ``Path`` (typer's own ``coerce_cli_path``
    checks, the same messages), and lists of those for ``list[str]`` / ``list[Path]``.
    Anything else (numbers from text, choices, files, a parser) goes to typer.
    tests/test_cli_coercion.py holds the two equal."""
    from pathlib import Path as _Path

    from typer._param_types import coerce_cli_path

    desc = param.type_descriptor
    info = desc.parameter_info
    multi = param.multiple or param.nargs == -1
    if value is None:
        return True, (() if multi else None)
    if (desc.file_annotation is not None or info.parser is not None
            or getattr(info, "click_type", None) is not None):
        return False, None
    ann = desc.annotation

    def leaf(kind: Any, item: Any) -> tuple[bool, Any]:
        if kind is str and type(item) is str:
            return True, item
        if (kind is int and type(item) is int and info.min is None and info.max is None
                and not info.clamp):
            return True, item
        if kind is _Path and info.path_type is None and (
                isinstance(item, _Path) or (type(item) is str and "\x00" not in item
                                             and str(_Path(item)) == item)):
            # a string Path(...) leaves as it is: typer's checks on it are those on the Path
            # pydantic would make, its messages quote it alike; the result made a Path
            rv = coerce_cli_path(item, info, path_type=None if isinstance(item, str) else _Path,
                                 param=param, ctx=ctx)
            return True, _Path(rv)  # type: ignore[arg-type]
        return False, None

    if multi or getattr(ann, "__origin__", None) is list:
        args: tuple[Any, ...] = tuple(getattr(ann, "__args__", ()))
        if (getattr(ann, "__origin__", None) is not list or len(args) != 1
                or not isinstance(value, list | tuple)):
            return False, None
        out = []
        for item in value:
            ok, v = leaf(args[0], item)
            if not ok:
                return False, None
            out.append(v)
        return True, out
    return leaf(ann, value)


def _lazy_coercion() -> None:
    """typer's per-parameter coercion (:func:`_plain_value`) skipped where it is plain; a
    no-op on a typer without the hooks (its own coercion then runs as it always did)."""
    try:
        from typer import _click, _param_types, core
    except ImportError:  # a typer without its vendored click: nothing to skip
        return
    cls = getattr(core, "_TyperParameter", None)
    original = getattr(cls, "process_value", None)
    if (cls is None or original is None or not hasattr(cls, "get_runtime_param")
            or not hasattr(_param_types, "coerce_cli_path")
            or getattr(original, "_dsreplay", False)):
        return
    missing = _click.exceptions.MissingParameter

    def process_value(self: Any, ctx: Any, value: Any) -> Any:
        if getattr(self, "_runtime_param", None) is None:  # no adapter built for it yet
            try:
                done, plain = _plain_value(self, ctx, value)
            except AttributeError:  # a typer that keeps its parameters otherwise
                done, plain = False, None
            if done:  # the rest of typer's process_value, as it is
                if self.required and self.value_is_missing(plain):
                    raise missing(ctx=ctx, param=self)
                if self.callback is not None:
                    plain = self.callback(ctx, self, plain)
                return plain
        return original(self, ctx, value)

    process_value._dsreplay = True  # type: ignore[attr-defined]
    cls.process_value = process_value


_lazy_coercion()


MESSAGE_LIMIT = 600
"""Longest error message printed [characters]; wrapped library text is cut to fit."""


def one_line(message: str, limit: int = MESSAGE_LIMIT) -> str:
    """``message`` on one line: whitespace runs (newlines of wrapped library text) collapsed,
    control characters dropped, at most ``limit`` characters."""
    text = " ".join("".join(c if c.isprintable() else " " for c in message).split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _fail(message: str) -> None:
    typer.echo(f"dsreplay: error: {one_line(message)}", err=True)
    raise typer.Exit(code=2)


_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS,
                 errno.ENOTDIR, errno.EISDIR, errno.ENAMETOOLONG, errno.EFBIG)


def friendly(fn: F) -> F:
    """Turn dsreplay's own errors into one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except DsreplayError as exc:
            _fail(str(exc))
        except OSError as exc:  # H6: a full disk or an unwritable path is one line
            if exc.errno not in _WRITE_ERRNOS and "No space left" not in str(exc):
                raise
            _fail(f"cannot write {exc.filename or 'the output'}: {exc.strerror or exc}")
        except KeyboardInterrupt:
            typer.echo("dsreplay: interrupted; nothing half-written was left behind", err=True)
            raise typer.Exit(code=130) from None
        return None

    return wrapper  # type: ignore[return-value]


VERBOSITY = {"verbose": False}
"""Set by -v/--verbose (any command): stage times in the progress lines, library logging."""


def _set_verbose(value: bool) -> bool:
    if value:
        import logging

        VERBOSITY["verbose"] = True
        logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                            format="dsreplay: %(name)s: %(message)s")
    return value


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"dsreplay {version('dsreplay')}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="Print the version and exit.")] = False
          ) -> None:
    pass


class Progress:
    """The one progress display, on stderr: stage lines in stage order (``[ 30%] replay``;
    the library's ``done`` waits for the CLI's own stages, see :meth:`finish`) and bars for
    long loops (:meth:`bar`). Nothing with --quiet; elapsed times with --verbose."""

    def __init__(self, quiet: bool, verbose: bool | None = None) -> None:
        self.quiet = quiet
        self.verbose = VERBOSITY["verbose"] if verbose is None else verbose
        self.last = ""
        self.fraction = 0.0
        self.t0 = time.perf_counter()
        self.finished = False

    def __call__(self, stage: str, fraction: float) -> None:
        if self.quiet or stage in (self.last, "done"):
            return
        self.last = stage
        self.fraction = max(self.fraction, fraction)  # never backwards
        self.line(f"[{self.fraction * 100:3.0f}%] {stage}")

    def line(self, text: str) -> None:
        if self.verbose:
            text += f" ({time.perf_counter() - self.t0:.2f} s)"
        typer.echo(text, err=True)

    def finish(self) -> None:
        """``[100%] done``, once, after everything the command writes."""
        if not self.quiet and not self.finished:
            self.finished = True
            self.line("[100%] done")

    def bar(self, label: str, total: float, unit: str) -> Bar:
        return Bar(self, label, total, unit)


class Bar:
    """A progress bar: rich's (transient) when stderr is a terminal, else a plain line every
    10 % (no ``\\r`` frames in a redirected stderr)."""

    def __init__(self, owner: Progress, label: str, total: float, unit: str) -> None:
        self.owner, self.label, self.total, self.unit = owner, label, total, unit
        self.shown = -1
        self.live: Any = None
        if not owner.quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import Progress as RichProgress

            self.live = RichProgress(*RichProgress.get_default_columns(),
                                     console=Console(stderr=True), transient=True)
            self.live.start()
            self.task = self.live.add_task(f"{label} ({total:g} {unit})", total=total)

    def __call__(self, fraction: float) -> None:
        """Show ``fraction`` (0-1) of the total done."""
        fraction = min(1.0, max(0.0, fraction))
        if self.owner.quiet:
            return
        if self.live is not None:
            self.live.update(self.task, completed=fraction * self.total, total=self.total)
            return
        step = int(fraction * 10 + 1e-9)
        if step > self.shown:
            self.shown = step
            # its own scale, not the stage lines' "[ 60%]" (a sweep's bar follows its fit)
            self.owner.line(f"{self.label}: {fraction * self.total:.4g} of {self.total:.4g} "
                            f"{self.unit} ({step * 10}%)")

    def count(self, done: int, total: int) -> None:
        """Show ``done`` of ``total`` items (the total may grow)."""
        self.total = total
        self(done / max(1, total))

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None


def _fmt_vec(names: list[str], values: list[float] | None, ci: list[Any] | None = None) -> str:
    from dsreplay.ds.params import format_theta

    return format_theta(names, values, ci)


def print_summary(results: dict[str, Any], out_dir: Path) -> None:
    names = results["param_names"]
    inp = results.get("input", {})
    typer.echo(f"{inp.get('path', '?')} ({inp.get('format', '?')}): task "
               f"{results['task']['kind']}, {results['replay']['updates']} updates, "
               f"{results['replay']['adapting_updates']} adapting")
    typer.echo(f"theta0      {_fmt_vec(names, results['theta0'])}")
    typer.echo(f"theta_final {_fmt_vec(names, results['theta_final'])}")
    segs = results["segments"]
    typer.echo(f"{len(segs)} interaction segment(s)")
    for i, s in enumerate(segs):
        pe = s["pe"]
        cv = s["convergence"]
        status = cv.get("status") or ("converged" if s["converged"] else "not converged")
        conv = (f"converged after {s['convergence_time']:.1f} s" if s["converged"]
                else status + (f" ({cv['reason']})" if cv.get("reason") else ""))
        typer.echo(f"  [{i}] {s['t_start']:.2f}-{s['t_end']:.2f} s, adapting "
                   f"{','.join(s['adapted']) or 'nothing'}: {conv}")
        sel = [names.index(n) for n in s["adapted"]]
        sub = [names[j] for j in sel]
        if s.get("theta_star"):
            typer.echo("      theta* " + _fmt_vec(sub, [s["theta_star"][j] for j in sel],
                                                  [s["theta_star_ci"][j] for j in sel]))
        for n in (s.get("estimate") or {}).get("at_bound", []):
            lo, hi = results["task"]["params"][n]["min"], results["task"]["params"][n]["max"]
            typer.echo(f"      {n} on its bound: the intent lies outside [{lo:g}, {hi:g}] or "
                       "is not identified")
        typer.echo(f"      PE {'satisfied' if pe['satisfied'] else 'NOT satisfied'}: rank "
                   f"{pe['rank']}/{pe['size']}, lambda_min {pe['min_eigenvalue']:.3g}"
                   + (f", unexcited: {'; '.join(u['label'] for u in pe['unexcited'])}"
                      if pe["unexcited"] else "")
                   + (f" (worst {pe['window']:.3g} s window of Eq. 13, "
                      f"{pe['worst_window'][0]:.2f}-{pe['worst_window'][1]:.2f} s; segment "
                      f"average rank {pe['average']['rank']}/{pe['average']['size']})"
                      if pe.get("average") and pe.get("worst_window") else ""))
        ev = s.get("error_vs_truth")
        if ev:
            typer.echo(f"      vs truth: end {json.dumps(_round(ev['theta_end']))}, "
                       f"batch {json.dumps(_round(ev['theta_star']))}")
    for n in results.get("input", {}).get("notes", []):  # streams: tf, wrench bias/frame
        typer.echo(f"note: {n}")
    for w in results.get("warnings", []):
        typer.echo(f"warning: {w}")
    typer.echo(f"results in {out_dir}/")


def _round(d: dict[str, float] | None) -> dict[str, float] | None:
    return None if d is None else {k: round(v, 4) for k, v in d.items()}


def _layers(config: Path | None) -> list[dict[str, Any]]:
    from dsreplay.fitting import parse_toml

    return [parse_toml(config)] if config is not None else []


def _sets(items: list[str] | None, pose: str | None, twist: str | None,
          wrench: str | None, more: dict[str, str] | None = None) -> dict[str, Any]:
    from dsreplay.fitting import parse_set
    from dsreplay.fitting.config import merge

    sets = parse_set(items or [])
    topics = {k: v for k, v in (("pose", pose), ("twist", twist), ("wrench", wrench)) if v}
    topics.update(more or {})
    if topics:
        sets = merge(sets, {"streams": topics})
    return sets


ConfigOpt = Annotated[Path | None, typer.Option("--config", "-c", help="TOML config file.",
                                                exists=True, dir_okay=False)]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override a key: "
                                                  "adaptation.epsilon=0.2 (repeatable).")]
PoseOpt = Annotated[str | None, typer.Option("--pose-topic", help="Topic of x_r (pose).")]
TwistOpt = Annotated[str | None, typer.Option("--twist-topic", help="Topic of xdot_r.")]
WrenchOpt = Annotated[str | None, typer.Option("--wrench-topic", help="Topic of F_ext.")]
PoseFieldOpt = Annotated[str | None, typer.Option(
    "--pose-field", help="Field path of the pose in a custom type (streams.pose_field), e.g. "
    "O_T_EE (a 4x4 column-major matrix), or a Pose/3/7 numbers; dsreplay inspect lists them.")]
TwistFieldOpt = Annotated[str | None, typer.Option(
    "--twist-field", help="Field path of xdot_r in a custom type (streams.twist_field).")]
WrenchFieldOpt = Annotated[str | None, typer.Option(
    "--wrench-field", help="Field path of F_ext in a custom type (streams.wrench_field), "
    "e.g. O_F_ext_hat_K.")]
PoseFrameOpt = Annotated[str | None, typer.Option(
    "--pose-frame", help="The pose is this tf frame's (streams.pose_frame), composed through "
    "/tf and /tf_static; dsreplay inspect lists the tree.")]
BaseFrameOpt = Annotated[str | None, typer.Option(
    "--base-frame", help="The frame the pose and the wrench are expressed in "
    "(streams.base_frame; default: the root of --pose-frame's tree).")]
ChildFrameOpt = Annotated[str | None, typer.Option(
    "--child-frame", help="Read one child frame of a tf/TransformStamped pose topic as logged "
    "(streams.child_frame; no composition).")]


def _flags(pose_field: str | None, twist_field: str | None, wrench_field: str | None,
           pose_frame: str | None, base_frame: str | None, child_frame: str | None
           ) -> dict[str, str]:
    """The stream flags as ``streams.*`` keys."""
    pairs = (("pose_field", pose_field), ("twist_field", twist_field),
             ("wrench_field", wrench_field), ("pose_frame", pose_frame),
             ("base_frame", base_frame), ("child_frame", child_frame))
    return {k: v for k, v in pairs if v}


TaskOpt = Annotated[str | None, typer.Option("--task", help="A built-in or registered task "
                                             "with its defaults (polishing, pickplace).")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress messages.")]
VerboseOpt = Annotated[bool, typer.Option("--verbose", "-v", callback=_set_verbose,
                                          help="Stage times and library log messages.")]
PluginOpt = Annotated[list[str] | None, typer.Option("--plugin", metavar="MODULE|FILE.py",
                      help="Import a module or a "
                      ".py file that registers your own DS (register_ds) before the task is "
                      "built (repeatable).")]


def _plugins(specs: list[str] | None) -> None:
    from dsreplay.plugins import load_plugins

    load_plugins(specs)


def default_out(log: Path) -> Path:
    name = log.name
    for suffix in (".mcap", ".bag", ".db3", ".csv", ".parquet"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return Path("reports") / (name or "log")


@app.command()
@friendly
def fit(logs: Annotated[list[Path], typer.Argument(help="ROS1 bag, ROS2 bag folder, MCAP, "
                                                  "CSV or Parquet file; several: a fleet, "
                                                  "or with --demonstration one joint fit.")],
        config: ConfigOpt = None, task: TaskOpt = None,
        out: Annotated[Path | None, typer.Option("--out", "-o", help="Output folder "
                                                 "(default reports/<log name>/).")] = None,
        set_: SetOpt = None, pose_topic: PoseOpt = None, twist_topic: TwistOpt = None,
        wrench_topic: WrenchOpt = None, pose_field: PoseFieldOpt = None,
        twist_field: TwistFieldOpt = None, wrench_field: WrenchFieldOpt = None,
        pose_frame: PoseFrameOpt = None, base_frame: BaseFrameOpt = None,
        child_frame: ChildFrameOpt = None, quiet: QuietOpt = False,
        verbose: VerboseOpt = False,
        no_report: Annotated[bool, typer.Option("--no-report", help="Skip the rerun "
                                                "recording and the HTML report.")] = False,
        plugin: PluginOpt = None,
        executor: ExecutorOpt = "local", scheduler: SchedulerOpt = None,
        workers: FleetWorkersOpt = 2,
        demonstration: Annotated[bool, typer.Option("--demonstration", help="Demonstrations "
                                 "(nothing adapted online): no force gate, alpha = 1, "
                                 "Theta* per demonstration and jointly over all LOGS.")]
        = False,
        ) -> None:
    """Replay the adaptation law over LOG: Theta(t), segments, Theta*, convergence, PE."""
    from dsreplay.fitting import fit as run_fit
    from dsreplay.fitting.fleet import is_fleet
    from dsreplay.outputs.results import finish_results, process_age, write_results

    if not demonstration and is_fleet(logs):  # H7: several logs, a folder or a glob
        gc_back_on()  # many fits in this process and the workers it forks
        _plugins(plugin)
        flags = _flags(pose_field, twist_field, wrench_field, pose_frame, base_frame,
                       child_frame)
        layers = _layers(config)
        sets = _sets(set_, pose_topic, twist_topic, wrench_topic, flags)
        if not any(str((lay.get("task") or {}).get("mode", "")) == "demonstration"
                   for lay in [*layers, sets]):  # [task] mode = "demonstration": joint fit
            _fit_fleet(logs, out, layers, task, sets, quiet, no_report, executor, scheduler,
                       workers)
            return
    for one in logs:
        if not one.exists():
            _fail(f"{one}: no such file or folder")
    log = logs[0]
    _plugins(plugin)
    flags = _flags(pose_field, twist_field, wrench_field, pose_frame, base_frame, child_frame)
    out_dir = out or default_out(log)
    # checked and locked now, written aside, swapped in; only dsreplay's default path may
    # create its parent folders
    dest = OutputFolder(out_dir, create_parent=out is None)
    progress = Progress(quiet)
    # timing_s["startup"]: the interpreter, the command line and its imports until the fit
    startup = process_age()
    if demonstration or len(logs) > 1:
        from dsreplay.fitting.demonstration import fit_demonstrations

        fr = fit_demonstrations(logs, config_layers=_layers(config), task=task,
                                sets=_sets(set_, pose_topic, twist_topic, wrench_topic,
                                           flags),
                                command=["dsreplay", *sys.argv[1:]], progress=progress,
                                demonstration=demonstration)
    else:
        if NO_GC["off"]:  # this process: one fit, its outputs, its end (main())
            from dsreplay.fitting.warmup import BEFORE_TABLES
            from dsreplay.outputs.results import arrow_without_pandas

            BEFORE_TABLES.append(arrow_without_pandas)
        fr = run_fit(log, config_layers=_layers(config), task=task,
                     sets=_sets(set_, pose_topic, twist_topic, wrench_topic, flags),
                     command=["dsreplay", *sys.argv[1:]], progress=progress,
                     warm=True, views=not no_report)  # later imports while the log is read
    t_out = time.perf_counter()
    if fr.warmup is not None:  # pyarrow imported in the background; rerun may still be
        fr.warmup.ready("tables")  # importing while the tables are written (_write_views joins)
    write_results(fr, dest.stage, json_file=False)
    if not no_report:
        from dsreplay.outputs.results import staged_views

        fr = staged_views(fr, dest.stage)  # the float64 streams freed: the views and
        _write_views(fr, dest.stage, progress)  # results.json draw from the staged tables
    finish_results(fr, dest.stage, t_out, startup)  # results.json last, with timing_s
    dest.commit()
    progress.finish()
    if not quiet and fr.results.get("mode") == "demonstration":
        from dsreplay.fitting.demonstration import summary_lines

        typer.echo("\n".join([*summary_lines(fr.results), f"results in {out_dir}/"]))
    elif not quiet:
        print_summary(fr.results, out_dir)


ExecutorOpt = Annotated[str, typer.Option("--executor", help="Several logs: local | dask.")]
SchedulerOpt = Annotated[str | None, typer.Option("--scheduler", help="Dask scheduler address "
                                                  "(with --executor dask).")]
FleetWorkersOpt = Annotated[int, typer.Option("--workers", help="Several logs: local worker "
                                              "processes.")]


def _fit_fleet(logs: list[Path], out: Path | None, layers: list[dict[str, Any]],
               task: str | None, sets: dict[str, Any], quiet: bool, no_report: bool,
               executor: str, scheduler: str | None, workers: int) -> None:
    """A fleet: one result folder per log in OUT, the dataset table and compare.html."""
    from dsreplay.fitting.fleet import FleetOptions, expand_logs, run_fleet
    from dsreplay.outputs.results import fleet_job
    from dsreplay.outputs.sweep import write_fleet_outputs

    if executor not in ("local", "dask"):
        _fail(f"--executor must be local or dask, got {executor!r}")
    if executor == "dask" and not scheduler:
        _fail("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    paths = expand_logs(logs)
    root = out or Path("reports") / "fleet"
    opts = FleetOptions(tuple(layers), task, sets, not no_report,
                        ("dsreplay", *sys.argv[1:]))
    res = run_fleet(paths, root, fleet_job, opts, executor=executor, scheduler=scheduler,
                    workers=workers, progress=Progress(quiet))
    written = write_fleet_outputs(res.summaries, root)
    for s in res.failed:
        typer.echo(f"dsreplay: {s['log']}: failed: {s['error']}", err=True)
    if not quiet:
        n_ok = len(res.summaries) - len(res.failed)
        typer.echo(f"{n_ok} of {len(res.summaries)} logs fitted; dataset table "
                   f"{written['parquet']}" + (f", comparison {written['html']}"
                                              if "html" in written else ""))
    if res.failed:
        raise typer.Exit(code=1)


def _write_views(fr: Any, out_dir: Path, progress: Progress) -> None:
    from dsreplay.outputs.results import write_views

    # rerun imported by the warm-up, not here too: joined once the views' arrays are made
    # (they import nothing new), before rerun is used; the tables may be written after
    # ready("tables") alone
    warmup = getattr(fr, "warmup", None)
    write_views(fr, out_dir, progress,  # drawn from the tables written: as report DIR does
                before_recording=None if warmup is None else warmup.join)


@app.command()
@friendly
def inspect(log: Annotated[Path, typer.Argument(help="The log to look into.")],
            config: ConfigOpt = None, pose_topic: PoseOpt = None, twist_topic: TwistOpt = None,
            wrench_topic: WrenchOpt = None, set_: SetOpt = None,
            pose_field: PoseFieldOpt = None, twist_field: TwistFieldOpt = None,
            wrench_field: WrenchFieldOpt = None, pose_frame: PoseFrameOpt = None,
            base_frame: BaseFrameOpt = None, child_frame: ChildFrameOpt = None,
            as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
            quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No notes and "
                                                "warnings.")] = False,
            verbose: VerboseOpt = False,
            ) -> None:
    """Topics, types, counts, rates, duration, and the streams fit would use."""
    from dsreplay.streams.load import inspect_log

    if not log.exists():
        _fail(f"{log}: no such file or folder")
    sets = _sets(set_, pose_topic, twist_topic, wrench_topic, _flags(
        pose_field, twist_field, wrench_field, pose_frame, base_frame, child_frame)
                 ).get("streams", {})
    cfg_streams = (_layers(config)[0].get("streams", {}) if config else {})
    info = inspect_log(log, {**cfg_streams, **sets})
    if as_json:
        typer.echo(json.dumps(info, indent=2, default=str))
        return
    typer.echo(f"{log} ({info.get('format')}), {info.get('duration', 0):.2f} s")
    for tp in info.get("topics", []):
        typer.echo(f"  {tp['topic']:<32} {tp['msgtype']:<40} {tp['count']:>9} msgs "
                   f"{(tp.get('rate') or 0):8.1f} Hz")
    streams = info.get("streams", {})
    if streams:
        typer.echo("streams fit would use:")
    for k, v in streams.items():
        if k == "extras":
            for name, ex in (v or {}).items():
                topic = ex.get("topic") if isinstance(ex, dict) else ex
                kind = f" ({ex.get('type')})" if isinstance(ex, dict) else ""
                typer.echo(f"  {name:<7} <- {topic}{kind}")
            continue
        if isinstance(v, dict):
            typer.echo(f"  {k:<7} <- {v.get('topic')} ({v.get('type')})")
        else:
            typer.echo(f"  {k:<7} <- {v if v is not None else '(none: estimated/absent)'}")
    for note in [] if quiet else info.get("notes", []):
        typer.echo(f"  note: {note}")
    _print_tf_and_fields(info)
    if info.get("selection_error"):
        typer.echo(f"cannot choose the streams: {info['selection_error']}")
    for w in [] if quiet else info.get("warnings", []):
        typer.echo(f"  warning: {w}")


def _print_tf_and_fields(info: dict[str, Any]) -> None:
    rows = info.get("tf") or []
    if rows:
        typer.echo("tf tree (frame <- parent; use --pose-frame FRAME --base-frame FRAME):")
        for r in sorted(rows, key=lambda r: (r["root"], r["frame"])):
            if r["parent"] is None:
                typer.echo(f"  {r['frame']:<28} (root)")
                continue
            how = "static" if r["static"] else (f"{r['rate']:.1f} Hz" if r["rate"]
                                                else "1 sample")
            typer.echo(f"  {r['frame']:<28} <- {r['parent']:<24} {how:<10} {r['topic']}")
    for topic, fields in (info.get("fields") or {}).items():
        typer.echo(f"numeric fields of {topic} (--pose-field / --twist-field / "
                   "--wrench-field):")
        for name, shape in fields.items():
            typer.echo(f"  {name:<32} {'x'.join(map(str, shape)) if shape else 'scalar'}")


@app.command()
@friendly
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Log to write (.mcap, .bag, or a "
                                      "ROS 2 bag folder).")],
    task: Annotated[str, typer.Option("--task", help="polishing | pickplace")] = "polishing",
    duration: Annotated[float, typer.Option("--duration", help="Logged time (s).")] = 60.0,
    robot: Annotated[str, typer.Option("--robot", help="LWR4 (KUKA LWR 4+), IIWA, Panda, "
                                       "... (physics engine).")] = "LWR4",
    intent: Annotated[str | None, typer.Option("--intent", help="The human's Theta*: "
                                               "cx=-0.45,cy=0.08,a=0.10,b=0.14,phi=0.5")] = None,
    interactions: Annotated[str | None, typer.Option("--interactions", help="Intervals (s): "
                                                     "10-40,55-85")] = None,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    log_rate: Annotated[float, typer.Option("--log-rate", help="Logging rate (Hz) (divides "
                                            "the 500 Hz control rate).")] = 500.0,
    no_adapt: Annotated[bool, typer.Option("--no-adapt", help="The robot keeps Theta(0).")]
    = False,
    fmt: Annotated[str | None, typer.Option("--format", help="mcap | ros1 | ros2-sqlite3 | "
                                            "ros2-mcap (default: ros1 for --out x.bag, "
                                            "else mcap)")] = None,
    engine: Annotated[str, typer.Option("--engine", help="physics (robosuite/MuJoCo) | "
                                        "kinematic (Eq. 8, exact, fast)")] = "physics",
    quiet: QuietOpt = False, verbose: VerboseOpt = False,
) -> None:
    """Simulate an interaction log with a known truth (robosuite physics by default)."""
    from dsreplay.sim.run import run_simulation, sim_config

    fmt = _log_format(out, fmt)
    if fmt not in ("mcap", "ros1", "ros2-sqlite3", "ros2-mcap"):
        _fail(f"--format must be mcap, ros1, ros2-sqlite3 or ros2-mcap, got {fmt!r}")
    if engine not in ("physics", "kinematic"):
        _fail(f"--engine must be physics or kinematic, got {engine!r}")
    from dsreplay.fitting.config import check_simulation

    check_simulation(duration, log_rate)  # H6: refused before work, with the figure
    cfg = sim_config(task, duration, robot, intent, interactions, seed, not no_adapt,
                     {"log_rate": log_rate})
    bar = Progress(quiet).bar("simulating", duration, "s")
    try:
        path = run_simulation(cfg, out, engine=engine, format=fmt,  # type: ignore[arg-type]
                              progress=bar)
        bar(1.0)  # written
    finally:
        bar.close()
    if not quiet:
        typer.echo(f"wrote {path}")


#: What each --format writes, and the --out extension that names it.
_EXTENSIONS = {".mcap": ("mcap", "an MCAP file"), ".bag": ("ros1", "a ROS 1 bag")}


def _log_format(out: Path, fmt: str | None) -> str:
    """--format, or the one --out's extension names; an extension that contradicts it is
    refused (``--format ros1 --out x.mcap`` would write a ROS 1 bag named .mcap)."""
    named = _EXTENSIONS.get(out.suffix.lower())
    if fmt is None:
        return named[0] if named else "mcap"
    if named and named[0] != fmt:
        _fail(f"--out {out} names {named[1]} but --format {fmt} writes "
              + ("a ROS 2 bag folder" if fmt.startswith("ros2") else
                 dict(_EXTENSIONS.values()).get(fmt, fmt))
              + f": use --format {named[0]}, or an --out without {out.suffix}"
              + (" (a folder)" if fmt.startswith("ros2") else
                 f" (e.g. {out.with_suffix('.bag' if fmt == 'ros1' else '.mcap')})"))
    return fmt


def _grid(items: list[str] | None) -> dict[str, list[Any]]:
    import tomllib

    grid: dict[str, list[Any]] = {}
    for item in items or []:
        if "=" not in item:
            _fail(f"--grid expects KEY=V1,V2,..., got {item!r}")
        key, raw = item.split("=", 1)
        try:
            values = tomllib.loads(f"v = [{raw}]")["v"]
        except tomllib.TOMLDecodeError:
            _fail(f"--grid {key}: values must be numbers or booleans, got {raw!r}")
        if not values:
            _fail(f"--grid {key}: give at least one value (KEY=V1,V2,...)")
        grid[key.strip()] = values
    return grid


def _ranges(items: list[str] | None) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for item in items or []:
        try:
            key, raw = item.split("=", 1)
            lo, hi = (float(v) for v in raw.split(","))
        except ValueError:
            _fail(f"--range expects KEY=LOW,HIGH, got {item!r}")
        out[key.strip()] = (lo, hi)
    return out


@app.command()
@friendly
def sweep(log: Annotated[Path, typer.Argument(help="The log to sweep over.")],
          config: ConfigOpt = None, task: TaskOpt = None,
          grid: Annotated[list[str] | None, typer.Option("--grid", help="A grid axis: "
                          "adaptation.epsilon=0.5,1,2 (repeatable; Cartesian product).")] = None,
          random: Annotated[int | None, typer.Option("--random", help="Also N random "
                            "configurations within --range (default: the grid's extent).")]
          = None,
          range_: Annotated[list[str] | None, typer.Option("--range", help="KEY=LOW,HIGH "
                            "for --random.")] = None,
          out: Annotated[Path | None, typer.Option("--out", "-o", help="Output folder.")] = None,
          executor: Annotated[str, typer.Option("--executor", help="local | dask")] = "local",
          scheduler: Annotated[str | None, typer.Option("--scheduler", help="Dask scheduler "
                               "address (with --executor dask).")] = None,
          workers: Annotated[int, typer.Option("--workers", help="Local worker processes.")]
          = 2,
          set_: SetOpt = None, pose_topic: PoseOpt = None, twist_topic: TwistOpt = None,
          wrench_topic: WrenchOpt = None, pose_field: PoseFieldOpt = None,
          twist_field: TwistFieldOpt = None, wrench_field: WrenchFieldOpt = None,
          pose_frame: PoseFrameOpt = None, base_frame: BaseFrameOpt = None,
          child_frame: ChildFrameOpt = None, quiet: QuietOpt = False,
          verbose: VerboseOpt = False, plugin: PluginOpt = None) -> None:
    """Compare hyper-parameters: every configuration a full fit on streams read once."""
    from dsreplay.fitting import fit as run_fit
    from dsreplay.outputs.sweep import run_sweep, write_sweep_outputs

    if not log.exists():
        _fail(f"{log}: no such file or folder")
    _plugins(plugin)
    if executor not in ("local", "dask"):
        _fail(f"--executor must be local or dask, got {executor!r}")
    if executor == "dask" and not scheduler:
        _fail("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    g = _grid(grid)
    if not g and not random:
        _fail("nothing to sweep: give --grid KEY=V1,V2 (and/or --random N with --range)")
    out_dir = out or default_out(log).with_name(default_out(log).name + "-sweep")
    if workers < 1:
        _fail(f"--workers must be at least 1, got {workers}")
    dest = OutputFolder(out_dir, create_parent=out is None)  # checked, locked, swapped in
    progress = Progress(quiet)
    fr = run_fit(log, config_layers=_layers(config), task=task,
                 sets=_sets(set_, pose_topic, twist_topic, wrench_topic, _flags(
                     pose_field, twist_field, wrench_field, pose_frame, base_frame,
                     child_frame)),
                 command=["dsreplay", *sys.argv[1:]], progress=progress)
    bar = progress.bar("sweep", 1, "runs")

    def tick(done: int, total: int) -> None:
        bar.count(done, total)

    df = run_sweep(fr.task, fr.streams, fr.config.hyper, g, random, _ranges(range_) or None,
                   fr.config.analysis, executor, scheduler, workers,  # type: ignore[arg-type]
                   tick, ground_truth=fr.ground_truth, baseline=True)
    bar.close()
    paths = write_sweep_outputs(df, dest.stage)
    dest.commit()
    progress.finish()
    if not quiet:
        ok = int((df["status"] == "ok").sum()) if "status" in df else len(df)
        typer.echo(f"{len(df)} configurations ({ok} ok) -> {out_dir}/ "
                   f"({', '.join(p.name for p in paths.values())})")


@app.command()
@friendly
def report(dirs: Annotated[list[Path], typer.Argument(help="Result folders of dsreplay fit.")],
           out: Annotated[Path | None, typer.Option("--out", "-o", help="Where the "
                          "comparison report goes (several folders).")] = None,
           quiet: QuietOpt = False, verbose: VerboseOpt = False,
           plugin: PluginOpt = None) -> None:
    """Re-render a report from its results, or compare several results in one report."""
    from dsreplay.outputs.results import load_results, write_results

    _plugins(plugin)

    for d in dirs:
        if not (d / "results.json").exists():
            _fail(f"{d}: no results.json (run dsreplay fit first)")
    if len(dirs) > 1:
        from dsreplay.outputs.compare_report import write_comparison_report

        path = write_comparison_report([load_results(d) for d in dirs],
                                       out or Path("reports") / "compare.html",
                                       labels=[d.name for d in dirs])
        if not quiet:
            typer.echo(f"wrote {path}")
        return
    from dsreplay.fitting import fit as run_fit
    from dsreplay.outputs.folder import current_tables, load_folder

    res = load_results(dirs[0])
    if current_tables(dirs[0]):  # no log, no re-fit
        dest = OutputFolder(dirs[0], keep=True, option="DIR")
        _write_views(load_folder(dirs[0]), dest.stage, Progress(quiet))
        dest.commit()
        if not quiet:
            typer.echo(f"re-rendered {dirs[0]}/report.html and recording.rrd from its files")
        return
    demo_logs = res.get("joint", {}).get("logs") if res.get("mode") == "demonstration" else None
    srcs = [Path(p) for p in demo_logs or [res.get("input", {}).get("path", "")]]
    for src in srcs:
        if not src.exists():
            _fail(f"the log behind {dirs[0]} ({src}) is gone; re-rendering needs it")
    saved = res.get("config", {})
    # the saved task section as it was, not merged over the log's embedded one
    again: dict[str, Any] = ({"task": saved["task"].get("kind"), "sets": {"task": saved["task"]}}
                             if isinstance(saved.get("task"), dict) else {})
    if demo_logs:
        from dsreplay.fitting.demonstration import fit_demonstrations

        fr = fit_demonstrations(srcs, config_layers=[saved], **again,
                                command=res.get("provenance", {}).get("command"),
                                progress=Progress(quiet))
    else:
        fr = run_fit(srcs[0], config_layers=[saved], **again,
                     command=res.get("provenance", {}).get("command"),
                     progress=Progress(quiet))
    dest = OutputFolder(dirs[0], keep=True, option="DIR")  # H6: the set is replaced whole
    write_results(fr, dest.stage, json_file=False)  # an older folder's tables, brought up
    _write_views(fr, dest.stage, Progress(quiet))
    dest.commit()
    if not quiet:
        typer.echo(f"re-rendered {dirs[0]}/report.html and recording.rrd")


@app.command()
@friendly
def view(path: Annotated[Path, typer.Argument(help="A result folder or a .rrd file.")],
         web: Annotated[bool, typer.Option("--web", help="Serve rerun's web viewer over HTTP "
                                           "and print its URL (no display needed).")] = False,
         bind: Annotated[str, typer.Option("--bind", help="Address the viewer's servers "
                                           "listen on; 0.0.0.0 to share with other "
                                           "machines.")] = "127.0.0.1",
         web_port: Annotated[int, typer.Option("--web-port", help="HTTP port of the web "
                                               "viewer (0: a free one).")] = 9090,
         grpc_port: Annotated[int, typer.Option("--grpc-port", help="Port of rerun's gRPC "
                                                "server (0: a free one).")] = 9876,
         quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the URL "
                                             "(--web).")] = False,
         verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Show rerun's own "
                                               "messages.")] = False) -> None:
    """Open the rerun viewer on a fit's recording, or serve the web viewer (--web)."""
    import os

    rrd = path / "recording.rrd" if path.is_dir() else path
    if not rrd.exists():
        _fail(f"{rrd}: no recording (run dsreplay fit without --no-report)")
    if not web and sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        _fail(f"no display to open the rerun viewer on (DISPLAY and WAYLAND_DISPLAY are "
              f"unset): dsreplay view {path} --web serves it on http://127.0.0.1:{web_port}")
    grpc_port = _free_port(bind, grpc_port, "--grpc-port")
    args = [*_rr("bind", bind), *_rr("port", str(grpc_port))]
    if web:
        web_port = _free_port(bind, web_port, "--web-port")
        args = [*_rr("serve-web"), *args, *_rr("web-viewer-port", str(web_port))]
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        host = f"[{host}]" if ":" in host else host
        typer.echo(f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{grpc_port}"
                   "%2Fproxy")
        if not quiet:
            typer.echo(f"rerun's web viewer on {rrd}, listening on {bind} (Ctrl-C to stop)",
                       err=True)
    if web:
        _exec_rerun([*args, str(rrd.resolve())], verbose)
    else:
        _native_viewer([*args, str(rrd.resolve())], verbose, path)


def _rr(flag: str, *values: str) -> list[str]:
    """One option of rerun's own command line: argv for rerun, not a hint to the user (so
    not spelt as a ``--flag`` literal, which tests/test_hints.py checks against ours)."""
    return ["--" + flag, *values]


def _free_port(bind: str, port: int, option: str) -> int:
    """``port`` if it can be bound on ``bind`` (0: a free one), else one line and exit 2."""
    import socket

    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((bind, port))
        except OSError as exc:
            _fail(f"cannot listen on {bind} port {port} ({exc.strerror or exc}): choose "
                  f"another with {option}" + (" or --bind" if port else " or check --bind"))
        return int(sock.getsockname()[1])


def _rerun_cmd(args: list[str]) -> list[str]:
    import os

    import rerun_cli  # type: ignore[import-untyped]

    exe = Path(rerun_cli.__file__).with_name("rerun" + (".exe" if os.name == "nt" else ""))
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "rerun_cli", *args]


def _native_viewer(args: list[str], verbose: bool, path: Path) -> None:
    """rerun's native viewer as a child; if it fails (no usable display), one line naming
    its error and --web, exit 2. Its banner and log only with --verbose."""
    import re
    import subprocess
    import tempfile

    with tempfile.TemporaryFile() as err:
        try:
            rc = subprocess.call(_rerun_cmd(args), stderr=None if verbose else err)
        except KeyboardInterrupt:
            rc = 130
        if rc not in (0, 130) and not verbose:
            err.seek(0)
            text = re.sub(r"\x1b\[[0-9;]*m", "", err.read().decode("utf-8", "replace"))
            lines = [ln for ln in text.splitlines() if "Error" in ln or "ERROR" in ln]
            _fail(f"rerun's viewer failed (exit {rc}): {lines[-1] if lines else 'no message'}"
                  f"; dsreplay view {path} --web serves it to a browser instead")
    raise typer.Exit(rc)


def _exec_rerun(args: list[str], verbose: bool) -> None:
    """Replace this process by rerun's viewer binary (signals go straight to it); its banner
    and log on stderr only with --verbose."""
    import os
    import subprocess

    cmd = _rerun_cmd(args)
    sys.stdout.flush()
    sys.stderr.flush()
    if os.name != "posix":
        raise typer.Exit(subprocess.call(cmd, stderr=None if verbose else subprocess.DEVNULL))
    if not verbose:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
    os.execv(cmd[0], cmd)


@app.command()
@friendly
def schema(check: Annotated[Path | None, typer.Option(
        "--check", help="Validate this results.json (or result folder) against the schema "
        "instead of printing it.")] = None) -> None:
    """Print the JSON Schema of results.json (the published one, generated from the
    results contract in dsreplay.outputs.contract)."""
    from dsreplay.outputs.contract import load_results, published_schema

    if check is None:
        typer.echo(json.dumps(published_schema(), indent=2))
        return
    load_results(check)  # a DataError (one line, exit 2) names the first bad key
    typer.echo(f"{check}: matches the results contract")


NO_GC = {"off": False}
"""Whether :func:`no_gc` turned the cyclic collector off in this process."""


def no_gc() -> None:
    """Python's cyclic garbage collector off for the rest of the process (one fit).

    A fit's arrays are freed by reference counting as usual; what the collector would find
    is the imports' and numba's object graphs, which it rescans again and again: 0.17-0.18 s
    of CPU per fit (the 1-minute sample and the hour alike: 400-odd collections, 3 of them
    over every object), the same peak RSS without it on the hour's fit. A fleet (many logs
    in one command, its worker processes forked from this one) turns it back on
    (:func:`gc_back_on`)."""
    import gc

    gc.disable()
    NO_GC["off"] = True


def gc_back_on() -> None:
    """Undo :func:`no_gc` (a no-op if it did not run)."""
    if NO_GC["off"]:
        import gc

        gc.enable()
        NO_GC["off"] = False


def app_for(args: list[str]) -> typer.Typer:
    """The app to run ``args`` with: when they start with a command's name, the app with that
    command alone (the same root options and callback), else the whole app. typer builds
    every command's parameters (their type hints evaluated) before it parses a single one:
    seven commands' worth for one. Shell completion (``_DSREPLAY_COMPLETE``) gets the whole
    app. tests/test_cli_coercion.py holds the help and the errors of both equal."""
    import copy
    import os

    from typer.main import get_command_name

    if not args or any(k.endswith("_COMPLETE") for k in os.environ):
        return app
    chosen = [c for c in app.registered_commands if c.callback is not None
              and (c.name or get_command_name(c.callback.__name__)) == args[0]]
    if len(chosen) != 1:
        return app
    one = copy.copy(app)
    one.registered_commands = chosen
    return one


def main() -> None:
    """``python -m dsreplay``: the app (:func:`app_for`), then :func:`fast_exit`.

    ``dsreplay fit`` runs without Python's cyclic garbage collector (:data:`NO_GC`) and
    with glibc's heap reusing its freed arrays
    (:data:`~dsreplay.fitting.fleet.FIT_MMAP_THRESHOLD`)."""
    if sys.argv[1:2] == ["fit"]:
        no_gc()
        from dsreplay.fitting.fleet import (
            FIT_MMAP_THRESHOLD,
            FIT_TRIM_THRESHOLD,
            malloc_thresholds,
        )

        malloc_thresholds(FIT_MMAP_THRESHOLD, FIT_TRIM_THRESHOLD, arenas=1)
    try:
        app_for(sys.argv[1:])()
    except SystemExit as exc:
        fast_exit(exc.code)
    fast_exit(0)


def fast_exit(code: object) -> None:
    """Exit with ``code`` (a ``SystemExit`` code) without the interpreter's teardown.

    Clearing the ~3000 modules of a fit (numba, scipy, pyarrow, rerun) costs 0.3-0.5 s after
    the work is done. The exit handlers still run (``atexit``: rerun's flush, logging,
    pending ``weakref.finalize`` callbacks, multiprocessing's children), then ``os._exit``.
    With another non-daemon thread alive, the usual exit (which joins it)."""
    import atexit
    import os
    import threading

    if isinstance(code, str):
        sys.stderr.write(code + "\n")
        code = 1
    status = 0 if code is None else code if isinstance(code, int) else 1
    main_thread = threading.main_thread()
    if any(t is not main_thread and t.is_alive() and not t.daemon
           for t in threading.enumerate()):
        sys.exit(status)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (dsreplay ... | head)
            status = status or 1
    os._exit(status)


if __name__ == "__main__":
    main()
