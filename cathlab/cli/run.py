"""``cathlab run | demo | train | tune``: runs of the node stack, in lockstep or as processes.

Each ``cmd_*`` takes the parsed namespace and hands typed values on; the work lives in
:mod:`cathlab.lockstep`, :mod:`cathlab.demo`, :mod:`cathlab.training` and :mod:`cathlab.tuners`.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from cathlab.cli.common import (
    SEED,
    format_table,
    int_in,
    load,
    resolve_scenario,
    scenario_args,
    search_bar,
    show_progress,
    tuner_for,
)
from cathlab.errors import Interrupted, UsageError
from cathlab.scenario import Scenario
from tuner import known_tuners


def cmd_run(args: argparse.Namespace) -> int:
    from cathlab.edge import check_record_path, check_viewer_url
    from cathlab.lockstep import run_lockstep
    from cathlab.options import from_args
    from cathlab.processes import open_telemetry

    check_record_path("--record", args.record)
    check_viewer_url("--viewer", args.viewer)
    scenario = load(args)
    tuner = tuner_for(args, scenario, quiet=args.json)
    _, rec = from_args(args)
    rec = replace(rec, footer=True)  # a run of seconds: the footer costs nothing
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

        scenario = load(args)
        print(f"cathlab demo --lockstep: {scenario.description or scenario.name}")
        tuner = tuner_for(args, scenario)
        print(format_table(run_lockstep(scenario, tuner=tuner, seed=args.seed).summary()))
        return 0
    from cathlab.edge import check_demo_flags
    from cathlab.options import check_duration, from_args
    from cathlab.realtime import StopFlag

    check_duration(args.duration)
    scenario = load(args)  # validate before starting anything
    check_demo_flags(args, args.tuner or scenario.tuner.name)
    from cathlab.hosts import check_hosts_flags

    check_hosts_flags(args.hosts, args.viewer, args.web)
    net, _ = from_args(args)
    net.apply(scenario, "slave")  # the slave's view of the network flags
    web = None
    if args.web:
        from cathlab.cli.tools import start_web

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

    from cathlab.edge import check_out_path
    from cathlab.training import evaluate, fine_tune_agent, from_scenario, train
    from tuner.drl.config import PRESETS
    from tuner.drl.policy import save_policy
    from tuner.drl.train import save_curves

    out = check_out_path("--out", args.out)
    check_out_path("--out", out.with_suffix(".png"))  # the curves go beside it
    scenario = load(args)
    agent = None
    if args.init is not None:
        if args.agent is not None:
            raise UsageError("--agent with --init: the policy being fine-tuned decides the "
                             "agent (drop --agent)")
        from tuner.drl import load_policy

        trained = load_policy(args.init)  # PolicyError: one line at the edge
        config, env_kwargs = from_scenario(scenario, trained.config)
        try:
            agent = fine_tune_agent(trained, config, seed=args.seed)
        except ValueError as exc:
            raise UsageError(f"--init {args.init}: {exc}") from None
        what = f"fine-tuning {args.init} on {scenario.name}"
    else:
        name = args.agent or "paper"
        config, env_kwargs = from_scenario(scenario, PRESETS[name])
        what = f"training the {name} DRL tuner on {scenario.name}"
    steps = config.steps if args.steps is None else args.steps
    if args.episodes is not None:
        episodes = args.episodes
    else:  # the preset's budget; a fine-tuning run gets the paper's 20 episodes
        episodes = 20 if agent is not None else config.episodes
    if args.env_steps is not None:
        env_steps = args.env_steps
    elif args.episodes is not None or agent is not None:
        env_steps = 0  # --episodes alone, or fine-tuning (20 episodes): episodes are the budget
    else:
        env_steps = config.env_steps
    # The turns held at setpoint 0 at an episode's start (the paper's 10 of 100) must leave at
    # least one turn to measure, or a tiny budget measures nothing.
    config = replace(config, episodes=episodes, steps=steps, env_steps=env_steps,
                     zero_first=min(config.zero_first, steps - 1))
    budget = (f"{env_steps} env steps ({steps}-step episodes)" if env_steps
              else f"{episodes} episodes x {steps} steps")
    print(f"{what}: {budget}, seed {args.seed}", file=sys.stderr)
    t0 = _time.perf_counter()
    agent, metrics = train(config, env_kwargs, seed=args.seed, agent=agent,
                           progress=show_progress(quiet=args.quiet))
    wall = _time.perf_counter() - t0
    held = evaluate(agent, env_kwargs, seed=args.seed + 10_000, episodes=args.eval_episodes,
                    config=config)
    base = evaluate(None, env_kwargs, seed=args.seed + 10_000, episodes=args.eval_episodes,
                    config=config)
    meta = {"scenario": scenario.name, "command": " ".join(["cathlab", *sys.argv[1:]]),
            "metrics": metrics, "train_wall_s": wall,
            "init": str(args.init) if args.init is not None else None,
            "training": {"episodes": episodes, "steps": steps, "env_steps": agent.steps,
                         "teacher_env_steps": agent.teacher["env_steps"] if agent.teacher else 0},
            "evaluation": {"seed": args.seed + 10_000, "episodes": args.eval_episodes,
                           "final_error_mm_mean": held.mean_mm, "final_error_mm_std": held.std_mm,
                           "base_gains_final_error_mm_mean": base.mean_mm}}
    save_policy(agent, out, meta)
    png = save_curves(metrics, out.with_suffix(".png"), title=f"{scenario.name}, seed {args.seed}")
    if agent.teacher:
        t = agent.teacher
        print(f"teacher: {len(t['draws'])} draws, {t['demonstrations']} demonstrations, "
              f"{t['env_steps']} env steps (total with the agent's: {t['env_steps'] + agent.steps})")
    print(f"saved {out} and {png} ({wall:.1f} s of training)")
    print(f"held-out final error: {held.mean_mm:.4f} +- {held.std_mm:.4f} mm "
          f"(base gains {base.mean_mm:.4f} mm)")
    print(f"use it: cathlab run {args.scenario} --tuner drl --policy {out}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from cathlab.edge import check_out_path
    from cathlab.tuners import default_gains_path, save_gains, tune

    scenario = load(args)
    name = args.tuner
    out = check_out_path("--out", Path(args.out) if args.out else default_gains_path(scenario, name))
    print(f"tuning {scenario.name} with {name} ...", file=sys.stderr)
    with search_bar(name == "optimal" and show_progress(), f"tuning {scenario.name} (optimal)") \
            as progress:
        gains, details = tune(scenario, name, maxiter=args.maxiter, popsize=args.popsize,
                              workers=args.workers, progress=progress)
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


def add_commands(sub: argparse._SubParsersAction) -> None:
    """The subparsers of ``run``, ``demo``, ``train`` and ``tune``."""
    r = sub.add_parser("run", help="run a scenario in lockstep and print its metrics (mm)")
    scenario_args(r)
    r.add_argument("--tuner", choices=known_tuners(), help="tuner to use (overrides tuner.name)")
    r.add_argument("--gains", type=Path, metavar="FILE", help="run with gains saved by cathlab tune")
    r.add_argument("--policy", type=Path, metavar="FILE", help="policy file for --tuner drl")
    r.add_argument("--identify", action="store_true",
                   help="--tuner drl: identify the loop first (ZN's relay through the link) and, "
                   "while it crosses the network, take only gains the model holds stable")
    r.add_argument("--rank", type=int, metavar="K",
                   help="with --identify: the model picks, before the first setpoint, the gain set "
                   "held for the run among the policy's K best (1-48; 48: the whole grid)")
    r.add_argument("--shape", action="store_true",
                   help="with --identify: a second relay (with hysteresis) fits the plant's mass "
                   "and motor lag too, not only the loop's dead time and gain")
    r.add_argument("--rank-periods", type=int, metavar="P",
                   help="with --rank: the model scores a set by its RMS error at the ends of P "
                   "tuning periods of stepping setpoints (1-1000; default 1)")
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
    from cathlab.cli.tools import add_web_args

    add_web_args(d, "the live run (the viewer keeps serving after the run until Ctrl-C)")
    d.set_defaults(func=cmd_demo)

    tr = sub.add_parser("train", help="train a DRL tuner (the paper's agent or the adaptive one) "
                        "and save a policy file")
    scenario_args(tr, optional=True)
    from tuner.drl.config import PRESETS  # no torch: the parser stays quick

    tr.add_argument("--agent", choices=tuple(PRESETS),
                    help="the agent (tuner/drl/config.py PRESETS): the paper's DQN (default), "
                         "the adaptive one, the adaptive one rewarded by the log of each "
                         "window's final error (adaptive-final), the adaptive one with its "
                         "budget in env steps, 15,000 (adaptive-15k), or the adaptive one "
                         "taught first by the best held grid set per training draw "
                         "(adaptive-teacher), with DAgger's "
                         "aggregation (adaptive-dagger), with labels that also hold on each "
                         "draw's frictionless twin (adaptive-robust), with such labels that "
                         "must also hold without the stability shield (adaptive-shield-free), "
                         "with those and demonstrations from perturbed starts "
                         "(adaptive-perturbed), taught on 32 draws instead of 16 "
                         "(adaptive-shield-free-32), with DAgger roll-ins through the "
                         "blind turns (adaptive-shield-free-dagger), with those and a flag "
                         "of the loop's topology in view (adaptive-loop-flag), with "
                         "roll-ins through the first tracking windows too "
                         "(adaptive-tracking-dagger), the loop-flag one taught on 23 "
                         "draws (adaptive-loop-flag-23), that one with each draw's "
                         "gentlest surviving set among its label's candidates "
                         "(adaptive-gentlest), or on 16 loop draws and 7 slave-side ones "
                         "(adaptive-loop-stratified), that one with the teacher's "
                         "loop-delay cap on its actions (adaptive-loop-cap), and that cap "
                         "checked on each limit's frictionless twin, on 22 draws "
                         "(adaptive-loop-cap-twin), and that one holding the gains in force "
                         "under the cap (adaptive-loop-cap-in-force)")
    tr.add_argument("--init", type=Path, metavar="POLICY",
                    help="fine-tune this trained policy instead of starting from scratch "
                         "(episodic policy transfer)")
    tr.add_argument("--episodes", type=int_in(1),
                    help="episodes (default: the agent's budget; paper 20, adaptive 300; "
                         "20 with --init)")
    tr.add_argument("--env-steps", type=int_in(1), metavar="N",
                    help="the budget in env steps, whatever the episodes (default: the agent's; "
                         "adaptive-15k 15,000, the others count episodes, and so does a "
                         "fine-tuning run)")
    tr.add_argument("--steps", type=int_in(1),
                    help="tuning steps per episode (default: the scenario's setpoints.count; "
                         "paper 100)")
    tr.add_argument("--seed", type=SEED, default=0, help="seed (training is deterministic on CPU)")
    tr.add_argument("--out", default="policies/drl.pt", metavar="FILE.pt",
                    help="policy file (curves go to FILE.png)")
    tr.add_argument("--eval-episodes", type=int_in(1), default=3,
                    help="held-out evaluation episodes after training (default 3)")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train, tuner_override=False)

    tu = sub.add_parser("tune", help="tune the gains offline (zn, fuzzy, optimal) and save them")
    scenario_args(tu)
    tu.add_argument("--tuner", required=True, choices=("zn", "fuzzy", "optimal", "fixed"))
    tu.add_argument("--out", metavar="FILE", help="gains file (default tuned/<scenario>.<tuner>.json)")
    tu.add_argument("--maxiter", type=int_in(1), default=15, help="optimal: DE generations (default 15)")
    tu.add_argument("--popsize", type=int_in(1), default=8, help="optimal: DE population factor (default 8)")
    tu.add_argument("--workers", type=int_in(1), default=1, help="optimal: processes (default 1)")
    tu.set_defaults(func=cmd_tune, tuner_override=False)


__all__ = ["add_commands", "cmd_demo", "cmd_run", "cmd_train", "cmd_tune"]
