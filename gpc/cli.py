"""The ``gpc`` command: the one place that wires learners, teachers and observers together.

gpc teach ENV [--learner gpc|gpc-ns|coach] [--teacher oracle] [--episodes N] ...
gpc evaluate POLICY.npz [--episodes N] [--seed S] [--json]
gpc envs
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads (``gpc/__init__`` imports nothing heavy, so this runs first).
# numpy and scipy each bring an OpenBLAS; on two cores their idle threads spin against the loop, Rerun and
# each other, and with them a dashboard session of 30 Pendulum episodes took 2.45 s instead of 1.9 s. The
# GP's products are small enough that a second thread gains nothing. A variable already set is respected.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from types import FrameType  # noqa: E402

import numpy as np  # noqa: E402

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class CLIError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


# ---------------------------------------------------------------------------------------------- parsing
def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0 or math.isnan(value):
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 0, got {value}")
    return value


def _setting(text: str) -> tuple[str, object]:
    key, sep, raw = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. constant_rate=0.1), got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), tuple(value) if isinstance(value, list) else value


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and exit code 2, as for every other bad input
        self.exit(EXIT_USAGE, f"gpc: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="gpc", description="Gaussian Process Coach: teach a controller with corrections.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    teach = sub.add_parser("teach", help="run a teaching session", description="Run a teaching session.")
    teach.add_argument("env", metavar="ENV",
                       help="pendulum, cartpole, lunarlander, or any gymnasium id with a Box action space")
    teach.add_argument("--learner", default=None, choices=("gpc", "gpc-ns", "coach"),
                       help="gpc (custom input scaling; the default), gpc-ns (normalized scaling) or the coach "
                            "baseline")
    teach.add_argument("--teacher", default="oracle", choices=("oracle", "keyboard", "mixed"),
                       help="oracle: a simulated teacher that compares with a reference controller; keyboard: you, "
                            "with the arrow keys (needs a display); mixed: the oracle teaches and you may override")
    teach.add_argument("--keys", type=Path, default=None, metavar="FILE",
                       help="a key map (TOML or JSON: key = [action dimension, +1 or -1]) instead of the default")
    teach.add_argument("--fps", type=float, default=None,
                       help="steps per second when a person teaches (default: the env's own frame rate; lower it "
                            "to give yourself more time)")
    teach.add_argument("--correction-hz", type=float, default=10.0,
                       help="how often a held key corrects, per second (default 10)")
    teach.add_argument("--episodes", type=_count, default=10, help="episodes to teach (default 10)")
    teach.add_argument("--seed", type=_count, default=0,
                       help="seeds the env, the teacher and the learner (a whole number ≥ 0; default 0)")
    teach.add_argument("--feedback-rate", type=_probability, default=0.05,
                       help="γ: the oracle's probability of correcting a wrong action (default 0.05, the paper's)")
    teach.add_argument("--error-rate", type=_probability, default=0.0,
                       help="e: the probability that a correction points the wrong way (default 0)")
    teach.add_argument("--delta", type=_probability, default=0.05,
                       help="the oracle's dead-zone as a fraction of each action's range (default 0.05)")
    teach.add_argument("--feedback-schedule", default="constant", metavar="SCHEDULE",
                       help="constant; exp:TAU for γ·exp(-TAU·episode) as in D-COACH; linear:EPISODES for a "
                            "linear decay to 0 as in PPMP (default constant)")
    teach.add_argument("--active-learning", action="store_true",
                       help="the oracle corrects with the learner's query probability c_a·σ_h + γ_c instead of γ")
    teach.add_argument("--no-alr", action="store_true",
                       help="switch the adaptive learning rate off: use the constant rate r_c (fixed_rate)")
    teach.add_argument("--preset", default=None, choices=("tuned", "paper"),
                       help="tuned presets (the default) or the paper's Table II values")
    teach.add_argument("--set", dest="settings", type=_setting, action="append", default=[], metavar="KEY=VALUE",
                       help="override a learner setting, e.g. --set constant_rate=0.1 (repeatable)")
    teach.add_argument("--max-steps", type=_count, default=None, help="cap every episode at this many steps")
    teach.add_argument("--eval-episodes", type=_count, default=0,
                       help="after teaching, evaluate the policy without feedback on this many episodes")
    teach.add_argument("--policy-out", type=Path, default=None, metavar="PATH.npz", help="save the learner here")
    teach.add_argument("--policy-in", type=Path, default=None, metavar="PATH.npz",
                       help="continue teaching a saved learner")
    teach.add_argument("--save", type=Path, default=None, metavar="PATH.rrd",
                       help="the recording to write (default: recordings/<env>-<learner>-<teacher>-<time>.rrd)")
    teach.add_argument("--no-record", action="store_true", help="write no recording")
    teach.add_argument("--viewer", default=None, choices=("spawn", "serve", "none"),
                       help="spawn the native Rerun viewer, serve the web viewer on localhost, or none "
                            "(default: spawn when a display is there, none otherwise)")
    teach.add_argument("--map-size", type=_count, default=64, help="grid points per side of the maps (default 64)")
    teach.add_argument("--map-hz", type=float, default=4.0,
                       help="at most this many map refreshes per second (default 4)")
    teach.add_argument("--frame-every", type=_count, default=1, help="log every K-th frame (default 1)")
    teach.add_argument("--frame-hz", type=float, default=30.0,
                       help="at most this many frames per second of wall time; 0 for every frame (default 30)")
    teach.add_argument("--quiet", action="store_true", help="no progress output")

    ev = sub.add_parser("evaluate", help="run a saved policy without feedback",
                        description="Run a saved policy without feedback and report its returns.")
    ev.add_argument("policy", type=Path, metavar="POLICY.npz")
    ev.add_argument("--episodes", type=_count, default=10, help="episodes, at least 1 (default 10)")
    ev.add_argument("--seed", type=_count, default=10_000, help="seed of the evaluation episodes (default 10000)")
    ev.add_argument("--env", default=None, help="the environment (default: the one the policy was taught on)")
    ev.add_argument("--json", action="store_true", help='print {"returns": [...], "mean": ..., "std": ...}')

    rep = sub.add_parser("reproduce", help="run the paper's studies",
                         description="Run the paper's studies with simulated teachers and summarise them.")
    rep.add_argument("study", choices=("robustness", "learning-rate", "active-learning", "all"),
                     help="robustness (GPC, GPC-NS, COACH × error rates), learning-rate, active-learning (Table I), "
                          "or all")
    rep.add_argument("--seeds", type=_count, default=5, help="training seeds per cell (default 5)")
    rep.add_argument("--episodes", type=_count, default=None,
                     help="episodes per run (default: pendulum 30, cartpole 20, lunarlander 50)")
    rep.add_argument("--envs", default="pendulum,cartpole,lunarlander",
                     help="comma-separated environments for the robustness study (default: all three)")
    rep.add_argument("--jobs", type=_count, default=None, help="parallel processes (default: the cores there are)")
    rep.add_argument("--out", type=Path, default=None,
                     help="output folder (default recordings/reproduce-<time>/); finished runs there are not rerun")

    shot = sub.add_parser("screenshot", help="save PNGs of a recording as the viewer shows it",
                          description="Open a recording in Rerun's headless viewer at its last step and save PNGs of "
                                      "the whole dashboard and of its maps (needs a Vulkan driver; on Debian "
                                      "mesa-vulkan-drivers renders on the CPU).")
    shot.add_argument("recording", type=Path, metavar="RECORDING.rrd")
    shot.add_argument("--out", type=Path, default=Path("screenshots"), help="output folder (default screenshots/)")
    shot.add_argument("--size", default="1600x1000", help="the viewer's window size (default 1600x1000)")

    ins = sub.add_parser("inspect", help="summarise a recording",
                         description="Summarise a recording: episodes, returns, corrections and entities.")
    ins.add_argument("recording", type=Path, metavar="RECORDING.rrd")
    ins.add_argument("--json", action="store_true", help="print the summary as JSON")

    envs = sub.add_parser("envs", help="list the environments, presets and reference controllers")
    envs.add_argument("--json", action="store_true", help="print the list as JSON")
    return parser


# ---------------------------------------------------------------------------------------------- helpers
class _StopFlag:
    """SIGINT/SIGTERM end the session after the current step; a second Ctrl-C stops at once."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, object] = {}

    def __call__(self) -> bool:
        return self.signal is not None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal = signum
        print("\ngpc: stopping after this step (saving what there is)…", file=sys.stderr)

    def __enter__(self) -> _StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _learner_for(args: argparse.Namespace, env: object, spec: object) -> object:
    import gpc
    from gpc.learner import PolicyFileError, load_learner

    overrides = dict(args.settings)
    if args.no_alr:
        overrides["adaptive_rate"] = False
    if args.policy_in is not None:
        # A saved learner continues with the settings it was taught with; silently ignoring new ones would
        # make a session do something other than what its command line says.
        given = [name for name, value in (("--set", args.settings), ("--no-alr", args.no_alr),
                                          ("--preset", args.preset), ("--learner", args.learner)) if value]
        if given:
            raise CLIError(f"--policy-in continues a saved learner with its own settings; drop {', '.join(given)}")
        try:
            learner = load_learner(args.policy_in)
        except PolicyFileError as exc:
            raise CLIError(str(exc)) from exc
        if getattr(learner, "env_id", spec.name) != spec.name:
            raise CLIError(
                f"{args.policy_in} was taught on {learner.env_id!r}, not {spec.name!r}: "
                f"use `gpc teach {learner.env_id} --policy-in {args.policy_in}`"
            )
        return learner
    try:
        return gpc.make_learner(args.learner or "gpc", env, variant=args.preset or "tuned", **overrides)
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from exc


def _teacher_for(args: argparse.Namespace, env: object, spec: object) -> object:
    if args.teacher == "oracle":
        return _oracle_for(args, env, spec)
    from teachers.keyboard import KeyboardTeacher, KeyboardUnavailable, MixedTeacher, default_keymap, load_keymap

    k = int(env.action_space.shape[0])
    try:
        keymap = load_keymap(args.keys, k) if args.keys is not None else default_keymap(spec.name, k)
        oracle = _oracle_for(args, env, spec) if args.teacher == "mixed" else None
        person = KeyboardTeacher(keymap, correction_hz=args.correction_hz)
    except (ValueError, KeyboardUnavailable) as exc:
        raise CLIError(str(exc)) from exc
    return person if oracle is None else MixedTeacher(oracle, person)


def _oracle_for(args: argparse.Namespace, env: object, spec: object) -> object:
    from teachers import REFERENCES, OracleTeacher, parse_schedule

    if spec.name not in REFERENCES:
        raise CLIError(
            f"the oracle needs a reference controller and {spec.name} has none (have: {', '.join(REFERENCES)}); "
            "pass one through the Python API: OracleTeacher(reference=...)"
        )
    try:
        schedule = parse_schedule(args.feedback_schedule, args.feedback_rate)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    return OracleTeacher(
        REFERENCES[spec.name], env.action_space.low, env.action_space.high, feedback_rate=schedule,
        error_rate=args.error_rate, delta=args.delta, seed=args.seed, active_learning=args.active_learning,
    )


def _resolve_env(name: str, render_mode: str | None = None) -> tuple[object, object]:
    from gpc.envs import UnknownEnvironment, UnsupportedEnvironment, make_env, resolve

    try:
        spec = resolve(name)
        return spec, make_env(spec, render_mode=render_mode)
    except (UnknownEnvironment, UnsupportedEnvironment) as exc:
        raise CLIError(str(exc)) from exc


def _has_display() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _recording_path(args: argparse.Namespace, spec: object, learner: object) -> Path:
    import time

    if args.save is not None:
        if args.save.suffix != ".rrd":
            raise CLIError(f"--save expects a path ending in .rrd, got {args.save}")
        return args.save
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("recordings") / f"{spec.name.replace('/', '_')}-{learner.name}-{args.teacher}-{stamp}.rrd"


def _dashboard(spec: object, save: Path | None, viewer: str, args: argparse.Namespace, keys_text: str = "",
               real_time: bool = False) -> object:
    from viz import RerunDashboard

    # A person watches in real time: every frame, and maps as fresh as a correction.
    return RerunDashboard(spec, save, viewer=viewer, map_size=args.map_size,
                          map_hz=max(args.map_hz, 10.0) if real_time else args.map_hz,
                          frame_every=args.frame_every, frame_hz=0.0 if real_time else args.frame_hz,
                          teacher_label={"keyboard": "person", "mixed": "oracle (and a person)"}.get(
                              args.teacher, "simulated teacher (oracle)"),
                          keys_text=keys_text, frame_budget=1.0 if real_time else 0.05)


# ---------------------------------------------------------------------------------------------- commands
def cmd_teach(args: argparse.Namespace) -> int:
    """``gpc teach``."""
    import gpc
    from gpc.progress import ProgressBar, summary_table

    viewer = args.viewer or ("spawn" if _has_display() else "none")
    if args.map_size < 4 or args.frame_every < 1 or args.map_hz <= 0 or args.frame_hz < 0:
        raise CLIError("--map-size must be ≥ 4, --frame-every ≥ 1, --map-hz > 0 and --frame-hz ≥ 0")
    if args.fps is not None and not args.fps > 0:
        raise CLIError(f"--fps must be a positive number of steps per second, got {args.fps}")
    person = args.teacher in ("keyboard", "mixed")

    record = not args.no_record
    dashboard_on = record or viewer != "none"
    spec, env = _resolve_env(args.env, render_mode="rgb_array" if dashboard_on else None)
    try:
        learner = _learner_for(args, env, spec)
        if args.active_learning and not hasattr(learner, "human_models"):
            raise CLIError("--active-learning asks with the human model's uncertainty, which COACH does not have: "
                           "use --learner gpc or gpc-ns")
        teacher = _teacher_for(args, env, spec)
        observers: list = [] if args.quiet else [ProgressBar()]
        dashboard = None
        keys_text = ""
        if person:
            from teachers.keyboard import describe_keymap

            keys_text = describe_keymap(teacher.person.keymap if args.teacher == "mixed" else teacher.keymap)
        if dashboard_on:
            save = _recording_path(args, spec, learner) if record else None
            dashboard = _dashboard(spec, save, viewer, args, keys_text, real_time=person)
            observers.append(dashboard)
        fps = None
        if person:
            fps = args.fps or float(env.metadata.get("render_fps") or 30)
            print(f"the keys ({fps:g} steps per second):\n{keys_text}", file=sys.stderr)
        if not args.quiet:
            print(f"teaching {spec.name} ({spec.gym_id}) with {learner.name}, {args.teacher} teacher, "
                  f"{args.episodes} episodes, seed {args.seed}", file=sys.stderr)
        if dashboard is not None and dashboard.url:
            print(f"the web viewer is at {dashboard.url}", file=sys.stderr)
        with _StopFlag() as stop:
            try:
                history = gpc.teach(env, learner, teacher, args.episodes, seed=args.seed, observers=observers,
                                    stop=stop, max_steps=args.max_steps, fps=fps)
            finally:
                teacher.close()
                if dashboard is not None:
                    dashboard.close()
                if args.policy_out is not None:
                    path = learner.save(args.policy_out)
                    print(f"policy saved to {path}", file=sys.stderr)
        if dashboard is not None and dashboard.save is not None:
            beside = Path(sys.executable).with_name("rerun")
            viewer_cmd = str(beside) if beside.exists() else "rerun"
            print(f"recording saved to {dashboard.save}: open it with `{viewer_cmd} {dashboard.save}` "
                  f"or summarise it with `gpc inspect {dashboard.save}`", file=sys.stderr)
        eval_returns = None
        if args.eval_episodes and not history.interrupted:
            eval_returns = gpc.evaluate(env, learner, args.eval_episodes)
        print(summary_table(history, eval_returns))
        late = sum(e.late_steps for e in history.episodes)
        if fps and late:
            print(f"gpc: {late} steps fell more than a frame behind {fps:g} steps/s and were not made up "
                  "(try a lower --fps or a smaller --map-size)", file=sys.stderr)
        # Escape (the person ending the session) is a normal end; a signal is an interruption.
        return EXIT_INTERRUPTED if stop.signal is not None else 0
    finally:
        env.close()


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``gpc evaluate``."""
    import gpc
    from gpc.learner import PolicyFileError, load_learner

    if args.episodes < 1:
        raise CLIError("--episodes must be at least 1 to evaluate a policy")
    try:
        learner = load_learner(args.policy)
    except PolicyFileError as exc:
        raise CLIError(str(exc)) from exc
    env_name = args.env or getattr(learner, "env_id", "")
    if not env_name:
        raise CLIError(f"{args.policy} does not say which environment it is for: pass --env ENV")
    spec, env = _resolve_env(env_name)
    try:
        obs_dim = int(np.prod(env.observation_space.shape))
        if obs_dim != learner.observation_dim or env.action_space.shape != learner.action_low.shape:
            raise CLIError(
                f"{args.policy} expects {learner.observation_dim} states and {learner.action_low.size} actions; "
                f"{spec.name} has {obs_dim} and {env.action_space.shape[0]}"
            )
        returns = gpc.evaluate(env, learner, args.episodes, seed=args.seed)
    finally:
        env.close()
    if args.json:
        print(json.dumps({"returns": returns.tolist(), "mean": float(returns.mean()), "std": float(returns.std())}))
    else:
        print(f"{spec.name}: {returns.mean():.1f} ± {returns.std():.1f} over {len(returns)} episodes "
              f"(min {returns.min():.1f}, max {returns.max():.1f})")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    """``gpc inspect``."""
    import warnings

    from viz.inspect import RecordingError, summarize

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = summarize(args.recording)
        except RecordingError as exc:
            raise CLIError(str(exc)) from exc
    notes = [str(w.message) for w in caught if "no footer" in str(w.message)]
    if args.json:
        print(json.dumps({**summary, "notes": notes}, indent=2))
    else:
        returns = np.array(summary["returns"])
        print(f"{summary['path']} ({summary['bytes'] / 1e6:.1f} MB)")
        print(f"  episodes     {summary['episodes']}")
        if returns.size:
            print(f"  returns      first {returns[0]:.1f}, last {returns[-1]:.1f}, best {returns.max():.1f}")
        print(f"  corrections  {summary['corrections']} ({summary['feedback_events']} feedback events)")
        print(f"  dictionary   {summary['dictionary_size']} points at the end")
        blueprint = "yes" if summary["has_blueprint"] else "no"
        print(f"  timelines    {', '.join(summary['timelines'])}; blueprint: {blueprint}")
        print("  entities")
        for entity, info in summary["entities"].items():
            print(f"    {entity:40s} {info['rows']:7d} rows  {', '.join(info['archetypes'])}")
    for note in notes:
        print(f"gpc: warning: {note}", file=sys.stderr)
    return 0


def cmd_screenshot(args: argparse.Namespace) -> int:
    """``gpc screenshot``."""
    from viz.inspect import RecordingError, summarize
    from viz.screenshots import ScreenshotError, capture

    try:
        summarize(args.recording)  # a clear error for a missing or damaged file before starting a viewer
        saved = capture(args.recording, args.out, SCREENSHOT_VIEWS, window_size=args.size, optional=True)
    except (RecordingError, ScreenshotError) as exc:
        raise CLIError(str(exc)) from exc
    for name, path in saved.items():
        print(f"{name}: {path}")
    return 0


SCREENSHOT_VIEWS = {
    "policy": "policy P(s)",
    "learning_rate": "learning rate r(s)",
    "human_uncertainty": "σ_h over state × action",
}


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``gpc reproduce``."""
    import os
    import time

    from gpc import experiments as ex

    envs = tuple(e.strip() for e in args.envs.split(",") if e.strip())
    unknown = [e for e in envs if e not in ex.ENVS]
    if unknown or not envs:
        raise CLIError(f"--envs takes a comma-separated list of {', '.join(ex.ENVS)}; got {args.envs!r}")
    if args.seeds < 1 or (args.episodes is not None and args.episodes < 1):
        raise CLIError("--seeds and --episodes must be at least 1")
    studies = ex.STUDIES if args.study == "all" else (args.study,)
    out = args.out or Path("recordings") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    jobs = args.jobs or os.cpu_count() or 1
    runs = [run for study in studies for run in ex.plan(study, args.seeds, args.episodes, envs)]
    started = time.perf_counter()

    def progress(done: int, total: int, result: dict | None) -> None:
        if result is None:
            print(f"gpc reproduce: {total} runs, {done} already done in {out}, {jobs} processes", file=sys.stderr)
            return
        run = result["run"]
        case = f" ({run['case']})" if run["case"] else ""
        print(f"  [{done:4d}/{total}] {run['study']} {run['env']} {run['learner']}{case} e={run['error_rate']:g} "
              f"γ={run['feedback_rate']:.3g} seed {run['seed']}: final return {result['eval_return']:8.1f}  "
              f"({result['seconds']:.1f} s, {time.perf_counter() - started:6.0f} s so far)", file=sys.stderr)

    interrupted = False
    results: dict = {}
    try:
        # SIGINT/SIGTERM: let the running sessions finish, keep them, write what there is, exit 130.
        with _StopFlag() as stop:
            results = ex.run_sweep(runs, out, jobs, progress, stop=stop)
            if "active-learning" in studies and not stop():
                follow = ex.follow_up(runs, results)
                results.update(ex.run_sweep(follow, out, jobs, progress, stop=stop))
        if stop.signal is not None:
            raise KeyboardInterrupt
    except (KeyboardInterrupt, ex.SweepError) as exc:
        interrupted = True
        reason = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        print(f"gpc reproduce: {reason}; finished runs are kept and the next call resumes", file=sys.stderr)
        results = {}
        for path in (out / "runs").glob("*.json"):
            try:
                results[path.stem] = json.loads(path.read_text())
            except json.JSONDecodeError:
                continue
    seconds = time.perf_counter() - started
    cells = ex.write_outputs(out, results, seconds)
    from viz.curves import write_curves

    write_curves(out / "curves.rrd", cells)
    print((out / "summary.md").read_text())
    print(f"wrote {out / 'episodes.csv'}, {out / 'summary.md'} and {out / 'curves.rrd'} ({seconds / 60:.1f} min)",
          file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else 0


def cmd_envs(args: argparse.Namespace) -> int:
    """``gpc envs``."""
    from gpc.envs import ENVS, make_env

    rows = []
    for spec in ENVS.values():
        env = make_env(spec)
        cfg = spec.presets["gpc"]
        rows.append({
            "name": spec.name, "gym_id": spec.gym_id, "description": spec.description,
            "states": int(np.prod(env.observation_space.shape)), "actions": int(env.action_space.shape[0]),
            "reference": spec.reference_return,
            "preset_gpc": {k: getattr(cfg, k) for k in (
                "policy_variance", "policy_lengthscale", "policy_nu", "human_variance", "human_lengthscale",
                "constant_rate", "policy_weights")},
            "map": [spec.view_labels[i] for i in spec.slice_dims] if spec.view_labels else [],
        })
        env.close()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        p = r["preset_gpc"]
        print(f"{r['name']:12s} {r['gym_id']}: {r['description']}")
        print(f"{'':12s} {r['states']} states, {r['actions']} action(s); reference controller: {r['reference']}")
        print(f"{'':12s} gpc preset: c_p={p['policy_variance']} l_p={p['policy_lengthscale']} ν={p['policy_nu']} "
              f"c_h={p['human_variance']} l_h={p['human_lengthscale']} c_r={p['constant_rate']} "
              f"weights={p['policy_weights']}")
        print(f"{'':12s} maps over: {' × '.join(r['map'])}\n")
    print("Any other gymnasium id with a Box action space works too (gpc-ns needs no tuning).")
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "teach": cmd_teach,
    "evaluate": cmd_evaluate,
    "envs": cmd_envs,
    "inspect": cmd_inspect,
    "reproduce": cmd_reproduce,
    "screenshot": cmd_screenshot,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gpc`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except CLIError as exc:
        print(f"gpc: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gpc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `gpc inspect FILE | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
