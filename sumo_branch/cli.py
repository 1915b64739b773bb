"""The ``sumo-branch`` command.

::

    sumo-branch run SCENARIO [--planner NAME] [--seed N] [--random-initial]
                             [--gui [--gui-delay MS] [--gui-keep-open]]
                             [--out DIR] [--json] [--no-interaction]
                             [--fixed-probabilities] [-- SUMO_ARGS...]
    sumo-branch plan SCENARIO [--planner NAME] [--at T] [--seed N] [--random-initial]
                              [--json] [--plot FILE]
    sumo-branch animate RUN_DIR --out FILE.gif|mp4 [--episode ID] [--fps N] [--size WxH]
    sumo-branch scenarios            # list shipped scenarios and planners
    sumo-branch check SCENARIO...    # validate scenario files
    sumo-branch networks [--check] [NAME...]   # rebuild networks/ (netconvert, netgenerate)

Every error ends as one line on stderr and a non-zero exit status.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from . import cli_args

EXIT_USAGE = 2
EXIT_ERROR = 1


def _split_passthrough(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` at the first ``--``: our options, then SUMO's."""
    argv = list(argv)
    if "--" in argv:
        index = argv.index("--")
        return argv[:index], argv[index + 1 :]
    return argv, []


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sumo-branch",
        description="Branch MPC with interaction- and decision-aware human models in SUMO.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = commands.add_parser(
        "run",
        help="run one closed-loop episode",
        description="Run one closed-loop episode. SUMO options after `--` are passed through.",
    )
    run.add_argument("scenario", help="shipped scenario name (merge, ...) or path to a .toml")
    _planner_options(run)
    run.add_argument(
        "--seed",
        type=cli_args.seed,
        help="episode seed: SUMO's --seed and the HV's (or the light's) decision draw; with "
        "--random-initial also the initial state",
    )
    _random_initial_option(run)
    run.add_argument(
        "--gui",
        action="store_true",
        help="run sumo-gui (TraCI) instead of libsumo and draw each cycle's plan in it",
    )
    run.add_argument(
        "--gui-delay",
        type=cli_args.non_negative_float,
        metavar="MS",
        help="with --gui: wall time per simulation step [ms] (default: the step length, "
        "i.e. real time; 0: as fast as possible)",
    )
    run.add_argument(
        "--gui-keep-open",
        action="store_true",
        help="with --gui: leave sumo-gui open at the end (the run ends when it is closed)",
    )
    run.add_argument(
        "--out",
        type=cli_args.output_dir,
        help="write trajectories, summary and SUMO outputs here (created first)",
    )
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    plan = commands.add_parser(
        "plan",
        help="one planning cycle at time T (simulates to T first)",
        description="Simulate SCENARIO in closed loop up to --at T, then show that cycle's plan.",
    )
    plan.add_argument("scenario", help="shipped scenario name or path to a .toml")
    _planner_options(plan)
    plan.add_argument("--at", type=float, default=0.0, help="time of the cycle [s] (default 0)")
    plan.add_argument("--seed", type=cli_args.seed, help="episode seed (as for run)")
    _random_initial_option(plan)
    plan.add_argument("--json", action="store_true", help="print the Plan as one JSON object")
    plan.add_argument("--plot", type=Path, help="draw the cycle (PNG also writes a PDF)")

    commands.add_parser("scenarios", help="list shipped scenarios and planners")

    check = commands.add_parser("check", help="validate scenario files")
    check.add_argument("scenarios", nargs="+", help="names or paths")

    from . import animate_cli, bench_cli, study_cli

    study_cli.add_commands(commands)
    animate_cli.add_commands(commands)
    bench_cli.add_commands(commands)

    networks = commands.add_parser(
        "networks", help="rebuild networks/ with netconvert / netgenerate"
    )
    networks.add_argument("--check", action="store_true", help="compare, do not write")
    networks.add_argument("names", nargs="*", help="networks (default: all)")
    return parser


def _planner_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", help="planner name (default: the scenario's)")
    parser.add_argument(
        "--no-interaction",
        action="store_true",
        help="predict the HV as non-interactive (ignores the AV)",
    )
    parser.add_argument(
        "--fixed-probabilities",
        action="store_true",
        help="use the scenario's fixed branch probabilities instead of the decision model",
    )
    parser.add_argument(
        "--deadline-ms",
        type=cli_args.deadline_ms,
        help="time budget of a tree-MPC planning cycle [ms], or inf (planner.deadline_ms; "
        "default the scenario's: inf in the shipped ones, else half the period)",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        metavar="KEY=VALUE",
        type=cli_args.setting,
        action="append",
        default=[],
        help="a dotted scenario setting, its value as TOML (repeatable), e.g. "
        "--set active_humans=4 --set planner.d_safe_m=6.0",
    )


def _random_initial_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--random-initial",
        action="store_true",
        help="draw the initial state from the scenario's [initial] ranges with the seed",
    )


def _scenario(args: argparse.Namespace) -> tuple[Any, dict[str, float]]:
    """The scenario of ``run``/``plan`` with the command's overrides, and the random
    initial state drawn for it (empty without ``--random-initial``).

    Raises:
        ScenarioError: a bad file, or no ``[initial]`` ranges.
    """
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, **_overrides(args))
    if not args.random_initial:
        return scenario, {}
    seed = scenario.settings.seed if args.seed is None else args.seed
    initial = scenario.random_initial(seed)
    return scenario.with_overrides(**initial), initial


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides: dict[str, Any] = dict(args.settings)
    if args.planner:
        overrides["planner.name"] = args.planner
    if args.no_interaction:
        overrides["planner.interaction"] = False
    if args.fixed_probabilities:
        overrides["planner.fixed_probabilities"] = True
    if args.deadline_ms is not None:
        overrides["planner.deadline_ms"] = args.deadline_ms
    return overrides


def _format_summary(summary: dict[str, Any]) -> str:
    def number(value: Any, unit: str = "", digits: int = 2) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "-"
        return f"{value:.{digits}f}{unit}"

    solve = summary["solve_ms"]
    safe = not (summary["collision"] or summary["red_light_violation"])
    lines = [
        f"scenario {summary['scenario']}  planner {summary['planner']}  seed {summary['seed']}",
        (
            "  HV decisions       "
            + ", ".join(f"{k} {v or '-'}" for k, v in summary["hv_decisions"].items())
            if summary.get("hv_decisions")
            else f"  HV decision        {summary['hv_decision'] or '-'}"
            + (
                f" (P_cross {summary['p_cross_at_branch']:.3f})"
                if summary.get("p_cross_at_branch") is not None
                else ""
            )
        ),
        f"  safety             {'safe' if safe else 'UNSAFE'}: collision "
        f"{'yes' if summary['collision'] else 'no'}, red-light violation "
        f"{'yes' if summary['red_light_violation'] else 'no'}, min gap "
        f"{number(summary['min_gap_m'], ' m')}",
        f"  closed-loop cost   {number(summary['closed_loop_cost'])}",
        f"  travel time        {number(summary['travel_time_s'], ' s')}",
        f"  max deceleration   {number(summary['max_decel_mps2'], ' m/s^2')}",
        f"  planning cycles    {summary['planning_cycles']}: solve median "
        f"{number(solve['median'], ' ms', 3)}, p95 {number(solve['p95'], ' ms', 3)}, max "
        f"{number(solve['max'], ' ms', 3)}; solver failures {summary['solver_failures']}",
    ]
    if summary.get("fallbacks") or summary.get("safety_overrides"):
        lines.append(
            f"  fallbacks          {summary.get('fallbacks', 0)} cycles; safety layer "
            f"overrides {summary.get('safety_overrides', 0)}"
        )
    if summary.get("trips_end_s") is not None:
        unfinished = summary.get("trips_unfinished") or 0
        after = summary.get("trip_collisions") or []
        lines.append(
            f"  trips              SUMO's drivers after the window, until "
            f"{summary['trips_end_s']:.1f} s: "
            + ("every trip complete" if not unfinished else f"{unfinished} unfinished at the cap")
            + (f"; SUMO collisions after the window: {', '.join(after)}" if after else "")
        )
    for vehicle_id, seen in (summary.get("inference") or {}).items():
        decided = seen["decided"] or "never sure"
        after = "" if seen["t_decide_s"] is None else f" {seen['t_decide_s']:.1f} s after s_br"
        truth = "SUMO-driven" if seen["truth"] is None else f"world: {seen['truth']}"
        wrong = ", WRONG" if seen["wrong"] else ""
        lines.append(f"  inferred {vehicle_id:<10}{decided}{after} ({truth}{wrong})")
    if summary.get("initial"):
        drawn = ", ".join(f"{key} {value:g}" for key, value in summary["initial"].items())
        lines.insert(1, f"  random initial     {drawn}")
    for kind, path in summary.get("outputs", {}).items():
        lines.append(f"  wrote {kind:<17}{path}")
    return "\n".join(lines)


@contextlib.contextmanager
def _stdout_to_stderr(active: bool) -> Iterator[None]:
    """Send everything written to stdout (also by C code: SUMO, Ipopt) to stderr.

    With ``--json`` stdout must hold exactly one JSON object, whatever a library prints.
    """
    if not active:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _cmd_run(args: argparse.Namespace, sumo_args: list[str]) -> int:
    from .cosim import run_episode
    from .planners import make_planner

    if not args.gui and (args.gui_delay is not None or args.gui_keep_open):
        print("sumo-branch: --gui-delay and --gui-keep-open need --gui", file=sys.stderr)
        return EXIT_USAGE
    scenario, initial = _scenario(args)
    planner = make_planner(scenario.settings.planner.name, scenario)
    viewer = None
    if args.gui:
        from .plan_record import plans_header
        from .sumo.drawing import Scene
        from .sumo.viewer import GuiViewer

        scene = Scene.from_header(plans_header(scenario, planner.name, 0))
        viewer = GuiViewer(scene, delay_ms=args.gui_delay, keep_open=args.gui_keep_open)
    with _stdout_to_stderr(args.json):
        result = run_episode(
            scenario,
            planner,
            seed=args.seed,
            out_dir=args.out,
            gui=args.gui,
            sumo_args=sumo_args,
            viewer=viewer,
        )
    summary = {**result.summary, "initial": initial} if args.random_initial else result.summary
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        print(_format_summary(summary))
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from .planners import make_planner
    from .single_cycle import plan_at

    scenario, initial = _scenario(args)
    planner = make_planner(scenario.settings.planner.name, scenario)
    try:
        with _stdout_to_stderr(args.json):
            cycle = plan_at(scenario, planner, args.at, seed=args.seed)
    except ValueError as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return EXIT_USAGE
    plan = cycle.plan
    if args.plot is not None:
        from .figures import plan_figure, save_figure

        title = f"{scenario.name}, {planner.name}, t = {cycle.observation.t_s:.1f} s"
        written = save_figure(plan_figure(plan, title), args.plot)
        if not args.json:
            print("wrote " + ", ".join(str(p) for p in written))
    if args.json:
        document = {
            "scenario": scenario.name,
            "planner": planner.name,
            "t": cycle.observation.t_s,
            **({"initial": initial} if args.random_initial else {}),
            **plan.to_dict(),
        }
        print(json.dumps(document, allow_nan=False))
    elif args.plot is None:
        print(
            f"{scenario.name} {planner.name} t={cycle.observation.t_s:.1f} s: "
            f"u0 {plan.u0_mps2:+.3f} m/s^2, status {plan.status}, cost {plan.cost:.3f}, "
            f"solve {plan.solve_ms:.2f} ms"
        )
        for branch in plan.branches:
            print(
                f"  {branch.policy:<6} P={branch.probability:.3f} AV {branch.order:<6} "
                f"v_end {branch.av.v_mps[-1]:.2f} m/s"
            )
    return 0


def _cmd_scenarios() -> int:
    from .planners import planner_names
    from .scenario import load_scenario, shipped_scenarios

    print("scenarios:")
    for name in shipped_scenarios():
        print(f"  {name:<24}{load_scenario(name).settings.description}")
    print("planners:")
    for name, description in sorted(planner_names().items()):
        print(f"  {name:<24}{description}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from .scenario import load_scenario

    for name in args.scenarios:
        scenario = load_scenario(name)
        print(f"{scenario.file}: ok ({scenario.kind}, planner {scenario.settings.planner.name})")
    return 0


def _cmd_networks(args: argparse.Namespace) -> int:
    from .sumo import netbuild

    return netbuild.main([*(["--check"] if args.check else []), *args.names])


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sumo-branch``; returns the exit status."""
    ours, sumo_args = _split_passthrough(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(ours)
    if sumo_args and args.command != "run":
        print("sumo-branch: SUMO options after -- are only taken by 'run'", file=sys.stderr)
        return EXIT_USAGE
    from .scenario import refuse_global_scale

    try:
        refuse_global_scale(sumo_args)
    except ValueError as err:
        print(f"sumo-branch: options after --: {err}", file=sys.stderr)
        return EXIT_USAGE
    from .scenario import ScenarioError
    from .sumo.binaries import SumoNotFoundError
    from .sumo.session import SumoError

    try:
        if args.command == "run":
            return _cmd_run(args, sumo_args)
        if args.command == "plan":
            return _cmd_plan(args)
        from . import animate_cli, bench_cli, study_cli

        if args.command in study_cli.COMMANDS:
            return study_cli.run(args)
        if args.command in animate_cli.COMMANDS:
            return animate_cli.run(args)
        if args.command in bench_cli.COMMANDS:
            return bench_cli.run(args)
        if args.command == "scenarios":
            return _cmd_scenarios()
        if args.command == "check":
            return _cmd_check(args)
        return _cmd_networks(args)
    except ScenarioError as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyError as err:  # unknown planner and other lookups by name
        print(f"sumo-branch: {err.args[0]}", file=sys.stderr)
        return EXIT_USAGE
    except (SumoError, SumoNotFoundError, OSError) as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("sumo-branch: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
