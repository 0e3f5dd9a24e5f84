"""The ``cathlab`` command line.

Every command prints millimetres (the paper's unit); everything inside is SI. Errors in user input
end the command with one line on stderr naming the value and what is allowed (exit status 2).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

from cathlab.errors import Interrupted, UsageError
from cathlab.hosts import HostsError
from cathlab.scenario import Scenario, ScenarioError, describe_fields, load_scenario
from master import SetpointError
from net.bus import BusConnectError
from slave import GainError
from tuner import known_tuners

#: Shipped scenarios are package data (``cathlab/scenarios/``, also reachable as ``scenarios/``
#: at the repository root); a bare name like ``paper`` resolves there.
SHIPPED = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIO = "paper"


MAX_SEED = 2**31 - 1


def int_in(lo: int, hi: int | None = None):
    """An argparse ``type``: an integer in ``[lo, hi]``, else a usage error naming the range."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            rng = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer {rng}")
        return value

    parse.__name__ = "integer"
    return parse


SEED = int_in(0, MAX_SEED)


def resolve_scenario(name: str) -> Path:
    """A path as given, else ``scenarios/NAME.toml`` (cwd first, then the shipped folder).

    A bare name that is neither is a :class:`ScenarioError` listing the shipped scenarios,
    with the closest one suggested."""
    p = Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    for base in (Path.cwd() / "scenarios", SHIPPED):
        cand = base / f"{name}.toml"
        if cand.is_file():
            return cand
    if "/" not in name and not p.suffix:
        from cathlab.edge import did_you_mean

        names = sorted(q.stem for q in SHIPPED.glob("*.toml"))
        raise ScenarioError(f"scenario {name!r} not found{did_you_mean(name, names)} (shipped: "
                            f"{', '.join(names)}; or give a .toml file)")
    return p


def _load(args: argparse.Namespace) -> Scenario:
    scenario = load_scenario(resolve_scenario(args.scenario), overrides=args.set or None)
    if getattr(args, "tuner", None) and getattr(args, "tuner_override", True):
        scenario = scenario.edit(tuner=replace(scenario.tuner, name=args.tuner))
    return scenario


def format_table(summary: dict) -> str:
    """A human table of a run summary (mm)."""
    fe = summary["final_error_mm"]
    rows = [
        ("scenario", summary["scenario"]),
        ("plant", summary["plant"]),
        ("tuner", summary["tuner"]),
        ("seed", summary["seed"]),
        ("setpoints", summary["n_setpoints"]),
        ("final error (mm)", f"{fe['mean']:.4f} +- {fe['std']:.4f}  (max {fe['max']:.4f})"),
        ("RMS error (mm)", f"{summary['rms_error_mm']:.4f}"),
        ("IAE (mm s)", f"{summary['iae_mm_s']:.4f}"),
        ("max error (mm)", f"{summary['max_error_mm']:.4f}"),
    ]
    if summary.get("overshoot_pct_mean") is not None:
        rows.append(("overshoot (mean %)", f"{summary['overshoot_pct_mean']:.1f}"))
    st = summary.get("settling_time_s_mean")
    rows.append(("2% settling (mean s)",
                 f"{st:.3f} ({summary['settled_fraction'] * 100:.0f}% settled)" if st is not None
                 else f"never within the hold ({summary['settled_fraction'] * 100:.0f}% settled)"))
    if "tip" in summary:
        t = summary["tip"]["final_error_mm"]
        rows.append(("tip final error (mm)", f"{t['mean']:.4f} +- {t['std']:.4f}"))
    for axis, g in summary.get("final_gains", {}).items():
        rows.append((f"gains {axis}", f"kp={g['kp']:.4g} ki={g['ki']:.4g} kd={g['kd']:.4g}"))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(w)}  {v}" for k, v in rows)


def _tuner_for(args: argparse.Namespace, scenario: Scenario):
    from cathlab.tuners import build_tuner

    return build_tuner(scenario.tuner.name, scenario, gains_file=getattr(args, "gains", None),
                       policy=getattr(args, "policy", None))


def cmd_run(args: argparse.Namespace) -> int:
    from cathlab.edge import check_record_path, check_viewer_url
    from cathlab.lockstep import run_lockstep
    from cathlab.options import from_args
    from cathlab.processes import open_telemetry

    check_record_path("--record", args.record)
    check_viewer_url("--viewer", args.viewer)
    scenario = _load(args)
    tuner = _tuner_for(args, scenario)
    _, rec = from_args(args)
    with open_telemetry(rec, "lockstep", per_role_file=False, send_blueprint=True) as tel:
        result = run_lockstep(scenario, tuner=tuner, seed=args.seed, telemetry=tel)
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table(summary))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    if args.lockstep:
        from cathlab.lockstep import run_lockstep

        scenario = _load(args)
        print(f"cathlab demo --lockstep: {scenario.description or scenario.name}")
        tuner = _tuner_for(args, scenario)
        print(format_table(run_lockstep(scenario, tuner=tuner, seed=args.seed).summary()))
        return 0
    from cathlab.edge import check_demo_flags
    from cathlab.options import check_duration, from_args
    from cathlab.realtime import StopFlag

    check_duration(args.duration)
    scenario = _load(args)  # validate before starting anything
    check_demo_flags(args, args.tuner or scenario.tuner.name)
    from cathlab.hosts import check_hosts_flags

    check_hosts_flags(args.hosts, args.viewer, args.web)
    net, _ = from_args(args)
    net.apply(scenario, "slave")  # the slave's view of the network flags
    web = None
    if args.web:
        from cathlab.cli_tools import start_web

        web = start_web(args)
        args.viewer = web.grpc_url
        print(f"web viewer: {web.url}", flush=True)
    try:
        return _demo_processes(args, scenario, StopFlag(), web)
    finally:
        if web is not None:
            web.stop()


def _demo_processes(args: argparse.Namespace, scenario: Scenario, stop, web) -> int:
    """Run the demo's processes; ``stop`` (a StopFlag) turns Ctrl-C / SIGTERM into exit
    130 / 143 after the children are stopped; ``web`` keeps serving after the run."""
    import tempfile

    from cathlab.demo import run_demo

    net_args = []
    for flag in ("delay_ms", "jitter_ms", "loss"):
        v = getattr(args, flag)
        if v is not None:
            net_args += [f"--{flag.replace('_', '-')}", repr(v)]
    if args.jitter_dist:
        net_args += ["--jitter-dist", args.jitter_dist]
    print(f"cathlab demo: router, slave, tuner and master as processes over Zenoh "
          f"({scenario.name}, {args.duration:g} s, tuner {args.tuner or scenario.tuner.name}, "
          f"delay {args.delay_ms or 0:g} ms, jitter {args.jitter_ms or 0:g} ms, "
          f"loss {args.loss or 0:g}); Ctrl-C stops")
    from cathlab.hosts import hosts_context

    with tempfile.TemporaryDirectory(prefix="cathlab-demo-") as tmp, \
            hosts_context(args.hosts) as placement:
        tuner_args = ["--policy", str(args.policy)] if args.policy else []
        results = run_demo(str(resolve_scenario(args.scenario)), overrides=args.set or [],
                           net_args=net_args, tuner=args.tuner, tuner_args=tuner_args,
                           duration=args.duration,
                           workdir=Path(tmp), live=sys.stdout.isatty() or args.live,
                           record=Path(args.record) if args.record else None,
                           viewer=args.viewer, stop=stop, placement=placement)
        errors = {c: (Path(tmp) / f"{c}.err").read_text()[-2000:] for c in results}
    master, slave = results.get("master"), results.get("slave")
    if stop.signal is not None:
        raise Interrupted(stop.signal)
    if not master or "final_error_mm" not in master:
        print("cathlab: error: the demo did not complete; process logs:", file=sys.stderr)
        for role, text in errors.items():
            if text.strip():
                print(f"--- {role}\n{text}", file=sys.stderr)
        return 1
    summary = {"scenario": scenario.name, "plant": scenario.plant.variant,
               "tuner": (results.get("tuner") or {}).get("tuner", "?"), "seed": scenario.seed,
               **master}
    if slave:
        summary["final_gains"] = {"axial": dict(zip(("kp", "ki", "kd"), slave["gains_axial"],
                                                    strict=True))}
    print(format_table(summary))
    if slave:
        print(f"link: setpoint latency p50 {slave['latency_ms_p50']:.1f} ms, "
              f"p99 {slave['latency_ms_p99']:.1f} ms; loss {slave['setpoint_loss'] * 100:.1f} %; "
              f"stale drops {slave['stale_drops']}; rejects {slave['rejects']}; "
              f"slave deadline misses {slave['miss_rate'] * 100:.2f} % "
              f"(lateness p99 {slave['lateness_us_p99']:.0f} us)")
    if args.record:
        print(f"recording: {args.record}  (open it with: cathlab view {args.record}; "
              f"summary: cathlab info {args.record})")
    if web is not None:
        from cathlab.viewer import serve_until_stopped

        return serve_until_stopped(web, "the demo's recording")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    import time as _time

    from cathlab.training import evaluate, from_scenario, train
    from tuner.drl import DrlConfig
    from tuner.drl.policy import save_policy
    from tuner.drl.train import save_curves

    scenario = _load(args)
    config, env_kwargs = from_scenario(scenario, DrlConfig())
    out = Path(args.out)
    if not out.parent.is_dir():
        out.parent.mkdir(parents=True, exist_ok=True)
    print(f"training the DRL tuner on {scenario.name}: {args.episodes} episodes x {args.steps} "
          f"steps, seed {args.seed}", file=sys.stderr)
    t0 = _time.perf_counter()
    agent, metrics = train(config, env_kwargs, seed=args.seed, episodes=args.episodes,
                           steps=args.steps, progress=not args.quiet)
    wall = _time.perf_counter() - t0
    held = evaluate(agent, env_kwargs, seed=args.seed + 10_000, episodes=args.eval_episodes,
                    config=config)
    base = evaluate(None, env_kwargs, seed=args.seed + 10_000, episodes=args.eval_episodes,
                    config=config)
    meta = {"scenario": scenario.name, "command": " ".join(["cathlab", *sys.argv[1:]]),
            "metrics": metrics, "train_wall_s": wall,
            "training": {"episodes": args.episodes, "steps": args.steps},
            "evaluation": {"seed": args.seed + 10_000, "episodes": args.eval_episodes,
                           "final_error_mm_mean": held.mean_mm, "final_error_mm_std": held.std_mm,
                           "base_gains_final_error_mm_mean": base.mean_mm}}
    save_policy(agent, out, meta)
    png = save_curves(metrics, out.with_suffix(".png"), title=f"{scenario.name}, seed {args.seed}")
    print(f"saved {out} and {png} ({wall:.1f} s of training)")
    print(f"held-out final error: {held.mean_mm:.4f} +- {held.std_mm:.4f} mm "
          f"(base gains {base.mean_mm:.4f} mm)")
    print(f"use it: cathlab run {args.scenario} --tuner drl --policy {out}")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    """``cathlab reproduce|sweep|report ...``: the experiment scripts' own command lines."""
    import importlib

    return importlib.import_module(f"experiments.{args.command}").main(args.rest)


def cmd_tune(args: argparse.Namespace) -> int:
    from cathlab.tuners import default_gains_path, save_gains, tune

    scenario = _load(args)
    name = args.tuner
    print(f"tuning {scenario.name} with {name} ...", file=sys.stderr)
    gains, details = tune(scenario, name, maxiter=args.maxiter, popsize=args.popsize,
                          workers=args.workers)
    out = Path(args.out) if args.out else default_gains_path(scenario, name)
    save_gains(out, scenario, name, gains, details)
    for axis, g in gains.items():
        print(f"{axis:9s} kp={g.kp:.6g} ki={g.ki:.6g} kd={g.kd:.6g}")
    for k, v in details.items():
        print(f"{k:9s} {v:.6g}" if isinstance(v, float) else f"{k:9s} {v}")
    if out == default_gains_path(scenario, name):
        print(f"saved {out}  (cathlab run {args.scenario} --tuner {name} uses it)")
    else:
        print(f"saved {out}  (use it: cathlab run {args.scenario} --tuner {name} --gains {out})")
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    for p in sorted(SHIPPED.glob("*.toml")):
        try:
            s = load_scenario(p)
            print(f"{p.stem:12s} {s.description}")
        except ScenarioError as exc:  # a broken shipped file must still be listed, loudly
            print(f"{p.stem:12s} INVALID: {exc}")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    scenario = _load(args)
    rows = describe_fields(scenario.plant, "plant")
    w = max(len(r[0]) for r in rows)
    for key, value, unit, why in rows:
        print(f"{key.ljust(w)}  {value:<10.4g} {unit:8s} {why}")
    return 0


def _process(args: argparse.Namespace, role: str):
    """Scenario and typed options of a node process, everything checked before it starts."""
    from cathlab.edge import check_record_path, check_viewer_url
    from cathlab.options import check_duration, from_args

    check_duration(args.duration)
    check_record_path("--record", args.record)
    check_viewer_url("--viewer", args.viewer)
    scenario = _load(args)
    net, rec = from_args(args)
    net.apply(scenario, role)  # the impairment flags on this scenario: checked now, once
    return scenario, net, rec


def cmd_slave(args: argparse.Namespace) -> int:
    from cathlab.processes import run_slave

    scenario, net, rec = _process(args, "slave")
    return run_slave(scenario, net, rec, duration=args.duration, warmup=args.warmup,
                     rt_priority=args.rt_priority)


def cmd_master(args: argparse.Namespace) -> int:
    from cathlab.processes import run_master

    scenario, net, rec = _process(args, "master")
    return run_master(scenario, net, rec, duration=args.duration,
                      keyboard=args.input == "keyboard", step_mm=args.step_mm,
                      step_deg=args.step_deg, wait_slave=args.wait_slave)


def cmd_tuner(args: argparse.Namespace) -> int:
    from cathlab.processes import run_tuner

    scenario, net, rec = _process(args, "tuner")
    return run_tuner(scenario, net, rec, duration=args.duration, tuner=args.tuner,
                     policy=args.policy, online=args.online, checkpoint=args.checkpoint,
                     gains=args.gains, wait_slave=args.wait_slave)


def cmd_router(args: argparse.Namespace) -> int:
    from cathlab.options import check_duration
    from cathlab.processes import run_router

    check_duration(args.duration)
    if getattr(args, "secure", None):
        from cathlab.certs import run_secure_router

        return run_secure_router(args)
    return run_router(tuple(args.listen or ()), args.duration)


def cmd_certs(args: argparse.Namespace) -> int:
    from cathlab.certs import CertsError, main_certs

    try:
        print(main_certs(args.dir, force=args.force, dns=args.dns or (), ips=args.ip or ()))
    except CertsError as exc:
        raise ScenarioError(str(exc)) from None
    except OSError as exc:  # e.g. certs /proc/nope: a folder that cannot be made or written
        where = exc.filename or args.dir
        # In a container as the image's user, the mounted folder is someone else's.
        hint = (f"; run it as the folder's owner (uid {os.getuid()} here), in a container with "
                "docker run --user \"$(id -u):$(id -g)\"" if isinstance(exc, PermissionError) else "")
        raise UsageError(f"certs DIR {args.dir!r}: cannot write {str(where)!r} "
                         f"({exc.strerror or exc}){hint}") from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cathlab",
        description="Robotic catheter simulator: MuJoCo slave, PID gains tuned by RL, over Zenoh.",
    )
    from cathlab import __version__

    p.add_argument("--version", action="version", version=f"cathlab {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    from cathlab.cli_tools import complete_scenario

    def scenario_args(sp: argparse.ArgumentParser, optional: bool = False) -> None:
        if optional:
            a = sp.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                                help=f"scenario file or shipped name (default: {DEFAULT_SCENARIO})")
        else:
            a = sp.add_argument("scenario", help="scenario file or shipped name (e.g. paper)")
        a.completer = complete_scenario  # type: ignore[attr-defined]  (argcomplete)
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario key, e.g. --set setpoints.count=10 (repeatable)")

    r = sub.add_parser("run", help="run a scenario in lockstep and print its metrics (mm)")
    scenario_args(r)
    r.add_argument("--tuner", choices=known_tuners(), help="tuner to use (overrides tuner.name)")
    r.add_argument("--gains", type=Path, metavar="FILE", help="run with gains saved by cathlab tune")
    r.add_argument("--policy", type=Path, metavar="FILE", help="policy file for --tuner drl")
    r.add_argument("--seed", type=SEED, help="seed (overrides the scenario's)")
    r.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    r.add_argument("--record", metavar="FILE.rrd", help="write a Rerun recording of the run")
    r.add_argument("--viewer", metavar="URL", help="stream to a live Rerun viewer (gRPC URL)")
    r.add_argument("--recording-id", metavar="ID", help="recording id (default: a new one)")
    r.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="the embedded default: router, slave, tuner, master as "
                       "processes over Zenoh")
    scenario_args(d, optional=True)
    d.add_argument("--duration", type=float, default=20.0, metavar="S",
                   help="how long the master runs (default 20 s)")
    d.add_argument("--delay-ms", type=float, default=100.0,
                   help="injected one-way delay, ms (default 100: the paper's network)")
    d.add_argument("--jitter-ms", type=float, default=10.0, help="injected jitter, ms (default 10)")
    d.add_argument("--jitter-dist", choices=("uniform", "normal", "pareto"))
    d.add_argument("--loss", type=float, help="Bernoulli loss probability on received messages")
    d.add_argument("--tuner", choices=known_tuners(), help="tuner to use")
    d.add_argument("--policy", type=Path, metavar="FILE", help="policy file for --tuner drl")
    d.add_argument("--seed", type=SEED, help="seed (lockstep only)")
    d.add_argument("--lockstep", action="store_true",
                   help="run the scenario in one process on a virtual clock instead")
    d.add_argument("--live", action="store_true", help="live status line even when not a tty")
    d.add_argument("--record", metavar="FILE.rrd", help="write one Rerun recording of all processes")
    d.add_argument("--viewer", metavar="URL", help="stream to a live Rerun viewer (gRPC URL)")
    d.add_argument("--hosts", action="store_true",
                   help="run router, slave, tuner and master each on its own network host (a "
                   "network namespace linked by a veth pair; needs root)")
    from cathlab.cli_tools import add_tool_commands, add_web_args

    add_web_args(d, "the live run (the viewer keeps serving after the run until Ctrl-C)")
    d.set_defaults(func=cmd_demo)

    tr = sub.add_parser("train", help="train the paper's DRL tuner and save a policy file")
    scenario_args(tr, optional=True)
    tr.add_argument("--episodes", type=int_in(1), default=20, help="episodes (paper: 20)")
    tr.add_argument("--steps", type=int_in(1), default=100,
                    help="tuning steps per episode (paper: 100)")
    tr.add_argument("--seed", type=SEED, default=0, help="seed (training is deterministic on CPU)")
    tr.add_argument("--out", default="policies/drl.pt", metavar="FILE.pt",
                    help="policy file (curves go to FILE.png)")
    tr.add_argument("--eval-episodes", type=int_in(1), default=3,
                    help="held-out evaluation episodes after training (default 3)")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train, tuner_override=False)

    for name, helptext in (
        ("reproduce", "the paper's table: 100 setpoints x 10 trials for drl, zn, fuzzy, fixed, optimal"),
        ("sweep", "delay x jitter x loss x method x seed grid, both topologies, resumable"),
        ("report", "a markdown report of reproduce and sweep results with verdicts per claim"),
        ("robustness", "the same tuners on perturbed plants (mass, damping, friction, backlash, flexible)"),
    ):
        ex = sub.add_parser(name, help=helptext, add_help=False)
        ex.add_argument("rest", nargs=argparse.REMAINDER,
                        help=f"arguments of experiments/{name}.py (see: cathlab {name} --help)")
        ex.set_defaults(func=cmd_experiment, tuner_override=False)

    add_tool_commands(sub)  # view, info, nodes, echo, hz

    tu = sub.add_parser("tune", help="tune the gains offline (zn, fuzzy, optimal) and save them")
    scenario_args(tu)
    tu.add_argument("--tuner", required=True, choices=("zn", "fuzzy", "optimal", "fixed"))
    tu.add_argument("--out", metavar="FILE", help="gains file (default tuned/<scenario>.<tuner>.json)")
    tu.add_argument("--maxiter", type=int_in(1), default=15, help="optimal: DE generations (default 15)")
    tu.add_argument("--popsize", type=int_in(1), default=8, help="optimal: DE population factor (default 8)")
    tu.add_argument("--workers", type=int_in(1), default=1, help="optimal: processes (default 1)")
    tu.set_defaults(func=cmd_tune, tuner_override=False)

    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=cmd_scenarios)

    from cathlab.options import add_network_args, add_telemetry_args
    from cathlab.realtime import DEFAULT_RT_PRIORITY

    for role, helptext, func in (
        ("slave", "run the slave (PID loop around the MuJoCo plant) as a real-time process",
         cmd_slave),
        ("master", "run the master (setpoint source, operator metrics) as a process", cmd_master),
        ("tuner", "run the tuner (publishes gains live) as a process", cmd_tuner),
    ):
        sp = sub.add_parser(role, help=helptext)
        scenario_args(sp, optional=True)
        add_network_args(sp, role)
        add_telemetry_args(sp)
        sp.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds (master default: the scenario's length)")
        if role == "slave":
            sp.add_argument("--warmup", type=float, default=1.0, metavar="S",
                            help="deadline statistics start after S seconds (default 1)")
            sp.add_argument("--rt-priority", type=int_in(0, 99), default=DEFAULT_RT_PRIORITY,
                            metavar="N",
                            help="run the control loop under SCHED_FIFO at priority N, 1-99, "
                                 f"when permitted (default {DEFAULT_RT_PRIORITY}; 0: normal "
                                 "scheduling)")
        if role == "master":
            sp.add_argument("--input", choices=("scenario", "keyboard"), default="scenario",
                            help="setpoints from the scenario, or from the arrow keys")
            sp.add_argument("--step-mm", type=float, default=0.05,
                            help="keyboard: mm per Up/Down press (default 0.05)")
            sp.add_argument("--step-deg", type=float, default=5.0,
                            help="keyboard: degrees per Left/Right press (default 5)")
        if role in ("master", "tuner"):
            sp.add_argument("--wait-slave", type=float, default=10.0, metavar="S",
                            help="wait up to S seconds for a slave before starting (default 10)")
        if role == "tuner":
            sp.add_argument("--tuner", choices=known_tuners(), help="tuner (overrides tuner.name)")
            sp.add_argument("--policy", type=Path, metavar="FILE", help="policy file for --tuner drl")
            sp.add_argument("--online", action="store_true",
                            help="drl: keep learning from live transitions")
            sp.add_argument("--checkpoint", type=Path, metavar="FILE",
                            help="drl --online: checkpoint the policy here (atomically)")
            sp.add_argument("--gains", type=Path, metavar="FILE", help="gains saved by cathlab tune")
        sp.set_defaults(func=func)

    ro = sub.add_parser("router", help="run a Zenoh router (from Python; no zenohd needed)")
    ro.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="endpoint to listen on (default tcp/127.0.0.1:7447)")
    ro.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    ro.add_argument("--secure", metavar="DIR", help="TLS only (tls/ endpoints), mutual TLS, "
                    "user/password and access control from DIR = `cathlab certs` OUT/router")
    ro.set_defaults(func=cmd_router)

    ce = sub.add_parser("certs", help="make a local CA, router and per-role certificates and "
                        "passwords for the secure profile")
    ce.add_argument("dir", metavar="DIR", help="output folder (DIR/ca, DIR/router, DIR/<role>)")
    ce.add_argument("--dns", action="append", metavar="NAME",
                    help="another DNS name for the router certificate (repeatable)")
    ce.add_argument("--ip", action="append", metavar="ADDR",
                    help="another IP address for the router certificate (repeatable)")
    ce.add_argument("--force", action="store_true", help="replace an existing CA and every key")
    ce.set_defaults(func=cmd_certs)

    pa = sub.add_parser("params", help="print every plant parameter with its unit and rationale")
    scenario_args(pa, optional=True)
    pa.set_defaults(func=cmd_params)
    return p


EXPERIMENTS = ("reproduce", "sweep", "report", "robustness")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in EXPERIMENTS:  # their own argparse, --help included
        import importlib

        return importlib.import_module(f"experiments.{argv[0]}").main(argv[1:])
    from cathlab.cli_tools import autocomplete, unknown_command

    parser = build_parser()
    autocomplete(parser)
    unknown = unknown_command(parser, argv)
    if unknown:
        print(f"cathlab: error: {unknown}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ScenarioError, SetpointError, GainError, UsageError) as exc:
        print(f"cathlab: error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"cathlab: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except HostsError as exc:  # `demo --hosts` where namespaces cannot be made
        print(f"cathlab: error: {exc}", file=sys.stderr)
        return 1
    except BusConnectError as exc:  # a dead or missing router / peer: not a usage error
        print(f"cathlab: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("cathlab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away, e.g. `cathlab params | head`: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141


if __name__ == "__main__":
    sys.exit(main())
