"""`planner sweep`: scenarios x seeds x hyperparameters as independent trials, stored as each ends.

A sweep spec is a YAML mapping:

```yaml
name: scenario-4            # optional label (default: the spec file's stem); names --out's default
scenarios: [paper-4-*]      # preset names, fnmatch globs over preset names (in preset order), or
                            # scenario YAML paths (relative to the spec file)
seeds: [0, 1, 2]            # a list of distinct ints >= 0, or an int N meaning 0..N-1
policies: [dqn, distance, random]   # any of dqn, distance, random, exact, beam; dqn needs `train`
episodes: {random: 200}     # optional: episodes of each stochastic policy (default 1000 for random)
bound: auto                 # auto (the auto search on a state budget; the default) | exact | beam | none
train:                      # required with policy dqn, refused without it
  preset: default           # a training preset or a list of them (each one a trial axis)
  steps: 20000              # env steps per run; OR steps_per_slot: 3000 (times the scenario's tau);
                            # neither: the preset's own
  grid:                     # optional: the cartesian product of DQNConfig fields, each a list
    learning_rate: [1.0e-3, 3.0e-3]
  relaxations: true         # optional: false gives each run's certified lower bound (where the
                            # bound is not proven optimal) from the rank relaxation only: instant
                            # and weak, where the dual tables cost minutes at tau = 100
```

Every field is checked before anything runs; a bad one raises `SpecError` naming the field
("SPEC: field 'train.grid.lerning_rate': expected ..."). `expand_trials` makes one `Trial` per
scenario x preset x grid point x seed, in that order. `torch_threads` cannot be swept (a trial runs
on one thread), nor `total_steps` next to `steps` or `steps_per_slot`.

`run_sweep` runs in two kinds of job, on a local process pool (`spawn`) or as Ray tasks:
- a bound job per distinct scenario: the best known G (`bound`) and the G of the solver policies
  (exact within 60 s, beam), stored in the `bounds` table and handed to its trials, so that no
  trial repeats the solver;
- a trial: DQN training (with `policy dqn`) into a temporary folder on one CPU thread, stopping
  early at a proven optimum, then the other policies: distance over one episode, random over its
  `episodes`, episode k of trial seed s seeded s * episodes + k (disjoint between seeds). The
  worker returns the results and the small files (dqn.pt, dqn.json, metrics.csv); the parent
  writes them to DIR/trials/KEY/ and the row to DIR/sweep.db, committed per trial, so a crash
  loses only the trials in flight.
Trials run on the CPU (Ray: num_cpus=1, num_gpus=0; the pool hides CUDA too): many small networks
in parallel, and the same numbers from the pool and from Ray.

A worker that dies (killed, out of memory) breaks the local pool: the pool is rebuilt and every
trial that was in flight in it is run again, each one charged an attempt; past `retries` extra
attempts it is stored as failed. Ray retries lost tasks itself (`max_retries`). A Python exception
in a trial is not retried: the trial is stored as failed with the error's first line.
`--resume` runs what is not stored as done; a failed trial runs again.

The package: `spec` (the fields, their checks, the trials), `jobs` (what a worker runs), `store`
(the SQLite rows), `runners` (the pool, Ray, retries, `run_sweep`), `report` (table and plots),
`command` (`planner sweep`).
"""

from planner.experiments.sweep.command import cmd_sweep
from planner.experiments.sweep.report import markdown_table, report
from planner.experiments.sweep.runners import default_workers, run_sweep
from planner.experiments.sweep.spec import (
    POLICY_NAMES,
    RAY_MISSING,
    SpecError,
    SweepError,
    SweepInterrupted,
    SweepResult,
    SweepSpec,
    Trial,
    expand_trials,
    load_spec,
    spec_from_dict,
    spec_hash,
)
from planner.experiments.sweep.store import read_bounds, read_results

__all__ = [
    "POLICY_NAMES",
    "RAY_MISSING",
    "SpecError",
    "SweepError",
    "SweepInterrupted",
    "SweepResult",
    "SweepSpec",
    "Trial",
    "cmd_sweep",
    "default_workers",
    "expand_trials",
    "load_spec",
    "markdown_table",
    "read_bounds",
    "read_results",
    "report",
    "run_sweep",
    "spec_from_dict",
    "spec_hash",
]
