"""The adaptive DRL-PID benchmark: every tuner on every condition of a suite, judged as RL
practice asks (issue 14).

For each condition of the suite (:mod:`experiments.conditions`) and each method, evaluation
runs of ``setpoints`` setpoints (the paper's protocol: N(0.1, 0.05) mm held 1 s, the first ten
at 0) with held-out evaluation seeds, each scored by the mean final error of its windows after
the first ``warmup`` (the ten zero turns and ten more: the time an adaptive tuner gets; every
method is scored on the same windows).

Methods, all in the same gain bounds (the base scenario's tuner bounds):

* ``fixed``: the base scenario's gains (the paper's base gains);
* ``zn``: Ziegler-Nichols re-autotuned on each condition (a relay in the PID's place on the
  stack: through the network where the loop crosses it);
* ``fuzzy``: the 49-rule self-tuning fuzzy PID around each condition's ZN gains, its inputs
  scaled to the setpoint range (:func:`cathlab.tuners.fuzzy_for`);
* ``oracle``: the best fixed PID per condition, by differential evolution on a held-out seed,
  from a population that holds ZN's gains;
* ``oracle-final``: the best fixed PID per condition by the benchmark's own score: differential
  evolution, with the same budget and seed, on the mean final error of the windows after
  ``warmup`` (``oracle`` minimises IAE), from a population that holds the better of ZN's gains
  and the best of the action grid's 48 gain sets (:data:`tuner.actions.GRID`) on that score.
  Why: the IAE oracle is not the best fixed PID as scored: at its own tuning seed one grid set,
  (3, 0.3, 3), has 0.00018 mm on nominal against its 0.00060, and (0.8, 0.3, 0.8) 0.00053 on
  motor lag x2 against its 0.0017. The verdicts judge a method against the better of the two;
* ``oracle-nominal``: the nominal condition's oracle gains, held fixed on every condition: the
  best non-adaptive PID tuned once, the bar an adaptive tuner must clear to show that it
  adapts (where it matches each condition's own oracle, there was nothing to adapt to);
* learned methods: one policy file per training seed (``drl``: ours; ``drl-final``: ours
  rewarded by the log of each window's final error; ``drl-15k``: ours with its budget counted
  in env steps; ``drl-teacher``: ours taught by the best held grid set per training draw first,
  :mod:`tuner.drl.teacher`; ``drl-teacher-only``: the same runs stopped after the teacher's
  pre-training, an ablation; ``drl-dagger-only``: the teacher with DAgger's aggregation
  (preset ``adaptive-dagger``), stopped after it; ``drl-robust-only``: the teacher with labels
  that also hold on each draw's frictionless twin (preset ``adaptive-robust``), stopped after
  it; ``drl-shield-free-only``: such labels that must also hold without the stability shield
  (preset ``adaptive-shield-free``), stopped after its teacher; ``drl-perturbed-only``: those
  labels demonstrated from perturbed starts too (preset ``adaptive-perturbed``), stopped after
  its teacher; ``drl-shield-free-32-only``: the shield-free labels on 32 teacher draws instead
  of 16 (preset ``adaptive-shield-free-32``), stopped after its teacher;
  ``drl-shield-free-dagger-only``: the shield-free labels with DAgger roll-ins through the blind
  turns (preset ``adaptive-shield-free-dagger``), stopped after its teacher;
  ``drl-loop-flag-only``: those with a flag of the loop's topology in the observation (preset
  ``adaptive-loop-flag``), stopped after its teacher; ``drl-tracking-dagger-only``: those with
  DAgger roll-ins through the first 10 tracking windows too (preset
  ``adaptive-tracking-dagger``), stopped after its teacher; ``drl-loop-flag-23-only``: the
  loop-flag teacher on 23 draws instead of 16 (preset ``adaptive-loop-flag-23``), stopped after
  it; ``drl-gentlest-only``: that one with each draw's gentlest surviving set among the labels'
  twin candidates (preset ``adaptive-gentlest``), stopped after its teacher;
  ``drl-loop-stratified-only``: the loop-flag teacher on 16 loop draws and 7 slave-side ones
  (preset ``adaptive-loop-stratified``), stopped after its teacher; ``drl-loop-cap-only``: that
  one with the teacher's loop-delay cap on its actions (preset ``adaptive-loop-cap``,
  :mod:`tuner.drl.loopcap`), stopped after its teacher; ``drl-loop-cap-150-only``: the same
  preset trained with ``[train]`` loops of up to 150 ms instead of 100 (``--set
  train.loop_delay_s=[0.0,0.15]``), stopped after its teacher; ``drl-loop-cap-twin-only``: the
  cap checked on each limit's frictionless twin (preset ``adaptive-loop-cap-twin``), stopped
  after its teacher; ``drl-loop-cap-in-force-only``: that one whose cap also holds the gains in
  force under it (preset ``adaptive-loop-cap-in-force``), stopped after its teacher;
  ``drl-loop-cap-ident-only``: drl-loop-cap-only's policy files deployed with the live loop
  identified by ZN's relay experiment (:data:`IDENTIFIED_METHODS`, :mod:`tuner.loopmodel`);
  ``drl-loop-cap-ident-rank-only``: those, the model also choosing at reset, on either side of
  the network, the set held for the run among the policy's 4 best allowed grid sets (the one
  whose step it tracks best in a tuning period); ``drl-loop-cap-ident-rank48-only``: the same
  among all 48 (the model alone: the policy only masks); ``drl-loop-cap-ident-rank48-p10-only``:
  that one scoring each set over 10 tuning periods of stepping setpoints (``rank_periods``);
  ``drl-loop-cap-shape-only``, ``drl-loop-cap-shape-rank-only`` and
  ``drl-loop-cap-shape-rank48-only``: drl-loop-cap-ident-only, and the 4 and 48 rankings over
  10 periods, with the plant's shape identified too (:data:`IDENTIFIED`: a second relay);
  ``drl-paper``: the paper's agent),
  evaluated as deployed (the live tuner in the tuner node).

``zn`` and ``oracle`` are tuned once per condition (cached in ``OUT/tuned.csv``). Outputs in
``OUT``: ``results.csv`` (one row per run; resumable), ``table.md`` (per condition: IQM and its
stratified-bootstrap 95 % CI per method, ratios to ZN and to the oracle; per family, the
normalised scores), ``profiles.png`` (performance profiles), ``meta.json`` (the suite, the
policy files and methods of every run in the folder, and this invocation's run count and wall
time).

Example:
    >>> SUITES["small"].conditions
    ('nominal', 'mass_x2', 'loop_50')
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from experiments.conditions import FAMILY_OF, condition
from experiments.store import CsvStore

#: Unstable: the loop's error left 2 mm somewhere in the run.
UNSTABLE_MM = 2.0
ORACLE_SEED = 1000
FIXED_METHODS = ("fixed", "zn", "fuzzy", "oracle", "oracle-final", "oracle-nominal")
#: The methods whose gains are tuned per condition (``OUT/tuned.csv``)
TUNED_METHODS = ("zn", "oracle", "oracle-final")
#: method -> the (condition, tuned method) whose gains it runs with on every condition
TUNED_ON = {"oracle-nominal": ("nominal", "oracle")}
RESULT_FIELDS = ("condition", "family", "method", "train_seed", "eval_seed", "final_error_mm",
                 "max_error_mm", "unstable", "kp", "ki", "kd")
TUNED_FIELDS = ("condition", "method", "key", "kp", "ki", "kd")
class Identified(NamedTuple):
    """How a learned method deployed with the loop identified first is set up: the relay
    experiment ZN runs on each condition (the same one, at :data:`ORACLE_SEED`) fits a
    :class:`tuner.loopmodel.LoopModel` on the base scenario's nominal plant, and the tuner takes
    only actions it certifies while the loop crosses the network."""

    #: the model also fits the plant's shape, from a second relay with hysteresis
    #: (``identify_loop(shape=True)``)
    shape: bool = False
    #: the model also picks, at reset, the gain set held for the run among the policy's best K
    #: allowed ``set`` actions (:class:`tuner.drl.DrlTuner`'s ``rank``); 48 is the whole grid,
    #: so the policy only masks
    rank: int | None = None
    #: the tuning periods the model scores a set over (``rank_periods``)
    periods: int = 1


#: method -> how it identifies and uses the loop (every one runs drl-loop-cap-only's policies)
IDENTIFIED = {"drl-loop-cap-ident-only": Identified(),
              "drl-loop-cap-ident-rank-only": Identified(rank=4),
              "drl-loop-cap-ident-rank48-only": Identified(rank=48),
              "drl-loop-cap-ident-rank48-p10-only": Identified(rank=48, periods=10),
              "drl-loop-cap-shape-only": Identified(shape=True),
              "drl-loop-cap-shape-rank-only": Identified(shape=True, rank=4, periods=10),
              "drl-loop-cap-shape-rank48-only": Identified(shape=True, rank=48, periods=10)}
IDENTIFIED_METHODS = tuple(IDENTIFIED)


@dataclass(frozen=True)
class Suite:
    """Which conditions, how long the runs, how many evaluation seeds, the oracle's budget."""

    conditions: tuple[str, ...]
    setpoints: int = 60
    warmup: int = 20
    eval_seeds: tuple[int, ...] = (10_001, 10_002, 10_003)
    oracle_maxiter: int = 8
    oracle_popsize: int = 6
    #: shorter runs on the flexible catheter (its flexcomp is ~100x slower)
    flexible_setpoints: int = 30


SUITES: dict[str, Suite] = {
    "small": Suite(("nominal", "mass_x2", "loop_50"), setpoints=24, warmup=14,
                   eval_seeds=(10_001,), oracle_maxiter=2, oracle_popsize=3),
    "full": Suite(tuple(FAMILY_OF)),
    #: the nominal condition alone, five evaluation seeds (the paper scenario's check)
    "nominal": Suite(("nominal",), eval_seeds=(10_001, 10_002, 10_003, 10_004, 10_005)),
    #: the two loop conditions on 20 evaluation seeds disjoint from ``full``'s: how often a
    #: method leaves 2 mm there (``full``'s 3 seeds per training seed are few for a rate)
    "loops": Suite(("loop_50", "loop_100"), eval_seeds=tuple(range(10_004, 10_024))),
    #: the same on 20 more evaluation seeds, disjoint from both: ``loops`` was looked at run by
    #: run to design the loop-delay cap (``adaptive-loop-cap``), so it judges the cap here
    "loops-fresh": Suite(("loop_50", "loop_100"), eval_seeds=tuple(range(10_024, 10_044))),
    #: and on 20 more, disjoint from all three: ``loops-fresh``' counts for the cap (two
    #: 100 ms runs past 2 mm) led to training it on longer loops (``drl-loop-cap-150-only``),
    #: which is judged here
    "loops-fresh2": Suite(("loop_50", "loop_100"), eval_seeds=tuple(range(10_044, 10_064))),
    #: and on 20 more, disjoint from all four: ``loops-fresh2``' counts and two of its runs
    #: led to the twin check of the cap and to holding the gains in force under it
    #: (``drl-loop-cap-twin-only``, ``drl-loop-cap-in-force-only``), which are judged here
    "loops-fresh3": Suite(("loop_50", "loop_100"), eval_seeds=tuple(range(10_064, 10_084))),
    #: and on 20 more, disjoint from all five (and from 10,084, the seed of the fixed-gain runs
    #: that checked the identified loop's certificates while it was built): two ``loops-fresh3``
    #: traces led to identifying the live loop (``drl-loop-cap-ident-only``), judged here
    "loops-fresh4": Suite(("loop_50", "loop_100"), eval_seeds=tuple(range(10_085, 10_105))),
    #: every condition of ``full`` but the flexible catheter, on 5 evaluation seeds disjoint from
    #: every suite above: the identified model's pick among the policy's candidates
    #: (``drl-loop-cap-ident-rank-only``) and among all the grid's sets
    #: (``drl-loop-cap-ident-rank48-only``), built on the oracle's tuning seed, judged here
    "full-fresh": Suite(tuple(c for c in FAMILY_OF if c != "flexible"),
                        eval_seeds=tuple(range(10_105, 10_110))),
    #: the same conditions on 5 more evaluation seeds, disjoint from every suite above:
    #: ``full-fresh``' mass x2 (the one-point model misreads the heavier plant as dead time)
    #: led to fitting the plant's shape from a second relay and to scoring a set over 10
    #: periods of stepping setpoints (``drl-loop-cap-shape-rank-only``, ``-rank48-only``,
    #: ``drl-loop-cap-shape-only``, ``drl-loop-cap-ident-rank48-p10-only``), built on the
    #: oracle's tuning seed, judged here
    "full-fresh2": Suite(tuple(c for c in FAMILY_OF if c != "flexible"),
                         eval_seeds=tuple(range(10_110, 10_115))),
    #: the two loop conditions on 20 more evaluation seeds, disjoint from every suite above:
    #: how often the ``full-fresh2`` methods leave 2 mm across the network (5 seeds are few
    #: for a rate), judged here
    "loops-fresh5": Suite(("loop_50", "loop_100"), eval_seeds=tuple(range(10_115, 10_135))),
}


@dataclass(frozen=True)
class Task:
    """One evaluation run (picklable: it crosses into pool or Ray workers)."""

    base: dict            # the base scenario's TOML data
    base_dir: str | None
    condition: str
    method: str
    train_seed: int
    eval_seed: int
    setpoints: int
    warmup: int
    gains: tuple[float, float, float] | None = None
    policy: str | None = None

    @property
    def key(self) -> tuple[str, str, str, str]:
        return (self.condition, self.method, str(self.train_seed), str(self.eval_seed))


def _scenario(data: dict, base_dir: str | None, cond: str, setpoints: int) -> Any:
    from cathlab.scenario import load_scenario_data

    s = condition(load_scenario_data(data, base_dir=Path(base_dir) if base_dir else None), cond)
    sp = {**s.setpoints, "count": setpoints}
    return s.edit(setpoints=sp, duration_s=None)


def run_task(task: Task) -> dict[str, Any]:
    """Run one evaluation and return its results row."""
    import logging

    from cathlab.lockstep import run_lockstep
    from cathlab.tuners import TunedGains, fuzzy_for
    from slave import Gains

    logging.getLogger("cathlab").setLevel(logging.ERROR)  # rejected gains etc. are counted
    s = _scenario(task.base, task.base_dir, task.condition, task.setpoints)
    if task.method == "fuzzy":  # around this condition's ZN gains (the classic scheme)
        zn = task.gains or s.controller.axial
        tuner = fuzzy_for(s, base=Gains(*zn) if isinstance(zn, tuple) else zn)
    elif task.policy is not None:
        import torch

        from tuner.drl import DrlTuner

        torch.set_num_threads(1)
        how = IDENTIFIED.get(task.method, Identified())
        model = identified_model(task, s) if task.method in IDENTIFIED else None
        tuner = DrlTuner(task.policy, model=model, rank=how.rank, rank_periods=how.periods)
    else:
        g = Gains(*task.gains) if task.gains is not None else s.controller.axial
        tuner = TunedGains(task.method, {"axial": g, "rotation": s.controller.rotation})
    r = run_lockstep(s, tuner=tuner, seed=task.eval_seed, trace=False)
    fe = r.metrics.final_errors_mm()[task.warmup:]
    final = r.final_gains["axial"]  # the gains in effect at the end (no need for the summary)
    return {"condition": task.condition, "family": FAMILY_OF[task.condition],
            "method": task.method, "train_seed": task.train_seed, "eval_seed": task.eval_seed,
            "final_error_mm": float(np.mean(fe)) if fe.size else math.nan,
            "max_error_mm": float(r.metrics.max_error_mm),
            "unstable": bool(r.metrics.max_error_mm > UNSTABLE_MM),
            "kp": final.kp, "ki": final.ki, "kd": final.kd}


_MODELS: dict[tuple[str, str], Any] = {}


def identified_model(task: Task, s: Any) -> Any:
    """The :class:`tuner.loopmodel.LoopModel` of ``task``'s condition (scenario ``s``): ZN's relay
    experiment on it (at :data:`ORACLE_SEED`), fitted on the base scenario's nominal axial
    plant (and its shape too, from a second relay, where :data:`IDENTIFIED` says); cached per
    worker."""
    import json

    from cathlab.autotune import identify_loop
    from cathlab.scenario import load_scenario_data

    shape = IDENTIFIED[task.method].shape
    key = (task.condition, json.dumps(task.base, sort_keys=True, default=str), shape)
    if key not in _MODELS:
        nominal = load_scenario_data(task.base, base_dir=Path(task.base_dir) if task.base_dir
                                     else None).plant.axial
        _MODELS[key] = identify_loop(s, nominal=nominal, seed=ORACLE_SEED, shape=shape)
    return _MODELS[key]


def tune_task(job: tuple[dict, str | None, str, str, int, Suite]) -> dict[str, Any]:
    """ZN or an oracle for one condition (a worker's job)."""
    from cathlab.autotune import autotune_zn
    from cathlab.objective import PidObjective
    from cathlab.tuners import tuning_key
    from slave import Gains
    from tuner.actions import GRID
    from tuner.optimal import optimize_pid

    data, base_dir, cond, method, setpoints, suite = job
    s = _scenario(data, base_dir, cond, setpoints)
    zn = autotune_zn(s, seed=ORACLE_SEED).gains
    if method == "zn":
        g = zn
    else:  # the search starts from a population holding ZN's gains (clipped into the bounds)
        x0 = s.tuner.bounds.clip(zn)
        if method == "oracle-final":  # ... or the best grid set, if better on the same score
            obj = PidObjective.from_scenario(s, seed=ORACLE_SEED, criterion="final",
                                             warmup=suite.warmup)
            x0 = min([x0, *(s.tuner.bounds.clip(Gains(*c)) for c in GRID)], key=obj.evaluate)
        else:
            obj = PidObjective.from_scenario(s, seed=ORACLE_SEED)
        g = optimize_pid(obj, bounds=s.tuner.bounds, maxiter=suite.oracle_maxiter,
                         popsize=suite.oracle_popsize, seed=ORACLE_SEED, x0=x0).gains
    g = s.controller.gain_bounds.clip(g)
    return {"condition": cond, "method": method, "key": tuning_key(s, method),
            "kp": g.kp, "ki": g.ki, "kd": g.kd}


def map_jobs(fn: Callable[[Any], dict], jobs: Sequence[Any], workers: int,
             ray: str | None = None) -> Iterator[dict]:
    """``fn`` over ``jobs``: here, in a pool of spawned processes, or on a Ray cluster."""
    if ray is not None:
        from experiments.sweep import require_ray

        r = require_ray()
        r.init(address=None if ray == "local" else ray, ignore_reinit_error=True)
        remote = r.remote(fn)
        pending = [remote.remote(j) for j in jobs]
        while pending:
            done, pending = r.wait(pending, num_returns=1)
            yield r.get(done[0])
        return
    from experiments.reproduce import map_tasks

    yield from map_tasks(fn, jobs, workers)


@dataclass
class Benchmark:
    """One benchmark run into ``out`` (see the module docstring)."""

    base: Any                                  # the base Scenario
    out: Path
    suite: Suite
    policies: dict[str, list[tuple[int, str]]] = field(default_factory=dict)
    methods: tuple[str, ...] = FIXED_METHODS
    jobs: int = 2
    ray: str | None = None
    say: Callable[[str], None] = print

    def _setpoints(self, cond: str) -> int:
        return self.suite.flexible_setpoints if cond == "flexible" else self.suite.setpoints

    def tuned(self) -> dict[tuple[str, str], tuple[float, float, float]]:
        """ZN and oracle gains per condition (tuned now where the cache has none for the same
        content)."""
        from cathlab.tuners import tuning_key

        data = self.base.to_data(resolved=True)
        bd = str(self.base.base_dir) if self.base.base_dir else None
        store = CsvStore(self.out / "tuned.csv", TUNED_FIELDS, key=("condition", "method"))
        want = [(c, m) for c in self.suite.conditions for m in TUNED_METHODS
                if m in self.methods or (m == "zn" and "fuzzy" in self.methods)]
        want += [cm for m, cm in TUNED_ON.items() if m in self.methods and cm not in want]
        todo = []
        for c, m in want:
            key = tuning_key(_scenario(data, bd, c, self._setpoints(c)), m)
            row = store.done.get((c, m))
            if row is None or row["key"] != key:
                todo.append((data, bd, c, m, self._setpoints(c), self.suite))
        if todo:
            self.say(f"tuning zn/oracle on {len(todo)} condition(s) ...")
        for row in map_jobs(tune_task, todo, self.jobs, self.ray):
            store.append(row)
            self.say(f"  {row['condition']:10s} {row['method']:7s} "
                     f"({row['kp']:.4g}, {row['ki']:.4g}, {row['kd']:.4g})")
        store.finish()
        return {(r["condition"], r["method"]): (float(r["kp"]), float(r["ki"]), float(r["kd"]))
                for r in store.read()}

    def tasks(self, tuned: dict) -> list[Task]:
        data = self.base.to_data(resolved=True)
        bd = str(self.base.base_dir) if self.base.base_dir else None
        out: list[Task] = []
        for c in self.suite.conditions:
            common = dict(base=data, base_dir=bd, condition=c, setpoints=self._setpoints(c),
                          warmup=self.suite.warmup)
            for es in self.suite.eval_seeds:
                for m in self.methods:
                    g = tuned.get(TUNED_ON.get(m, (c, "zn" if m == "fuzzy" else m)))
                    out.append(Task(method=m, train_seed=0, eval_seed=es, gains=g, **common))
                for m, files in self.policies.items():
                    for ts, path in files:
                        out.append(Task(method=m, train_seed=ts, eval_seed=es, policy=path,
                                        **common))
        return out

    def run(self) -> Path:
        """Tune, evaluate (skipping runs already in results.csv), then write the table."""
        self.out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        tuned = self.tuned()
        store = CsvStore(self.out / "results.csv", RESULT_FIELDS,
                         key=("condition", "method", "train_seed", "eval_seed"))
        tasks = [t for t in self.tasks(tuned) if t.key not in store.done]
        self.say(f"benchmark: {len(tasks)} run(s) to do, {len(store.done)} already in "
                 f"{self.out / 'results.csv'}")
        for i, row in enumerate(map_jobs(run_task, tasks, self.jobs, self.ray), 1):
            store.append(row)
            if i % 20 == 0 or i == len(tasks):
                self.say(f"  {i}/{len(tasks)} runs ({time.perf_counter() - t0:.0f} s)")
        store.finish()
        rows = store.read()
        from experiments.bench_report import write_outputs

        table = write_outputs(rows, self.out)
        # The folder's policies and methods: a resumed run that adds one method keeps the
        # provenance of the rows already there (those of this run's methods replace theirs).
        from experiments.report_common import _meta

        before = _meta(self.out)
        policies = {**before.get("policies", {}), **self.policies}
        methods = list(dict.fromkeys([*before.get("methods", []), *self.methods]))
        meta = {"suite": asdict(self.suite), "base": self.base.name,
                "policies": policies, "methods": methods,
                # this invocation's: a resumed one reports only what it ran (tuning, runs, tables)
                "runs_this_invocation": len(tasks), "wall_s": time.perf_counter() - t0}
        from experiments.reproduce import versions, write_json_atomic

        write_json_atomic(self.out / "meta.json", {**meta, "versions": versions()})
        return table


def find_policies(folder: Path, prefix: str) -> list[tuple[int, str]]:
    """``(training seed, path)`` of ``folder/<prefix>-s<seed>.pt`` files, by seed: the whole
    name must match, so ``adaptive`` does not take ``adaptive-shield-free-only-s0.pt``."""
    name = re.compile(rf"{re.escape(prefix)}-s(\d+)\.pt")
    out = []
    for p in Path(folder).glob(f"{prefix}-s*.pt"):
        m = name.fullmatch(p.name)
        if m:
            out.append((int(m.group(1)), str(p)))
    return sorted(out)


def benchmark(base: Any, out: Path, *, suite: str | Suite = "full", jobs: int = 2,
              ray: str | None = None, policies: dict[str, list[tuple[int, str]]] | None = None,
              methods: Sequence[str] = FIXED_METHODS,
              say: Callable[[str], None] = print) -> Path:
    """Run the benchmark of ``base`` into ``out``; returns the path of ``table.md``."""
    s = SUITES[suite] if isinstance(suite, str) else suite
    return Benchmark(base=base, out=Path(out), suite=s, policies=dict(policies or {}),
                     methods=tuple(methods), jobs=jobs, ray=ray, say=say).run()


#: Policy files per learned method: ``<prefix>-s<seed>.pt`` (the agent preset that made it,
#: tuner/drl/config.py PRESETS) in the policies folder.
POLICY_PREFIXES = {"drl": "adaptive", "drl-final": "adaptive-final", "drl-15k": "adaptive-15k",
                   "drl-teacher": "adaptive-teacher", "drl-teacher-only": "adaptive-teacher-only",
                   "drl-dagger-only": "adaptive-dagger-only",
                   "drl-robust-only": "adaptive-robust-only",
                   "drl-shield-free-only": "adaptive-shield-free-only",
                   "drl-perturbed-only": "adaptive-perturbed-only",
                   "drl-shield-free-32-only": "adaptive-shield-free-32-only",
                   "drl-shield-free-dagger-only": "adaptive-shield-free-dagger-only",
                   "drl-loop-flag-only": "adaptive-loop-flag-only",
                   "drl-tracking-dagger-only": "adaptive-tracking-dagger-only",
                   "drl-loop-flag-23-only": "adaptive-loop-flag-23-only",
                   "drl-gentlest-only": "adaptive-gentlest-only",
                   "drl-loop-stratified-only": "adaptive-loop-stratified-only",
                   "drl-loop-cap-only": "adaptive-loop-cap-only",
                   "drl-loop-cap-150-only": "adaptive-loop-cap-150-only",
                   "drl-loop-cap-twin-only": "adaptive-loop-cap-twin-only",
                   "drl-loop-cap-in-force-only": "adaptive-loop-cap-in-force-only",
                   **dict.fromkeys(IDENTIFIED, "adaptive-loop-cap-only"),
                   "drl-paper": "paper"}


def run_benchmark(*, suite: str = "full", out: Path = Path("results/benchmark"), jobs: int = 2,
                  ray: str | None = None, scenario: str = "adaptive",
                  policies: Path | None = None, methods: Sequence[str] | None = None,
                  conditions: Sequence[str] | None = None,
                  say: Callable[[str], None] = print) -> Path:
    """``cathlab benchmark``: ``scenario`` (file or shipped name) on ``suite`` (or the subset
    ``conditions`` of it), the fixed methods plus every policy file of
    :data:`POLICY_PREFIXES` found in ``policies`` (default ``policies/<scenario name>``);
    returns the path of ``table.md``. Raises ``ValueError`` naming a bad suite, condition or
    method."""
    from dataclasses import replace

    from cathlab.scenario import load_scenario, resolve_scenario

    if suite not in SUITES:
        raise ValueError(f"--suite {suite!r}: expected one of {', '.join(SUITES)}")
    chosen_suite = SUITES[suite]
    if conditions:
        bad = [c for c in conditions if c not in chosen_suite.conditions]
        if bad:
            raise ValueError(f"--conditions {bad[0]!r}: expected a subset of the {suite} suite's "
                             + ", ".join(chosen_suite.conditions))
        chosen_suite = replace(chosen_suite, conditions=tuple(
            c for c in chosen_suite.conditions if c in conditions))
    known = (*FIXED_METHODS, *POLICY_PREFIXES)
    chosen = tuple(methods) if methods else known
    bad = [m for m in chosen if m not in known]
    if bad:
        raise ValueError(f"method {bad[0]!r}: expected one of {', '.join(known)}")
    base = load_scenario(resolve_scenario(scenario))
    policies = Path("policies") / base.name if policies is None else Path(policies)
    found = {m: find_policies(policies, POLICY_PREFIXES[m]) for m in POLICY_PREFIXES
             if m in chosen}
    for m, files in found.items():
        say(f"{m}: {len(files)} policy file(s) {POLICY_PREFIXES[m]}-s*.pt in {policies}"
            + ("" if files else " (none: skipped)"))
    return benchmark(base, Path(out), suite=chosen_suite,
                     jobs=jobs, ray=ray, policies={m: f for m, f in found.items() if f},
                     methods=[m for m in chosen if m in FIXED_METHODS], say=say)


__all__ = ["IDENTIFIED", "IDENTIFIED_METHODS", "POLICY_PREFIXES", "SUITES", "Benchmark",
           "Identified", "Suite", "Task", "benchmark", "find_policies", "identified_model",
           "run_benchmark", "run_task", "tune_task"]


if __name__ == "__main__":  # ``python -m experiments.benchmark``: a shim onto the command line
    import sys

    from cathlab.cli import main as cathlab_main

    sys.exit(cathlab_main(["benchmark", *sys.argv[1:]]))
