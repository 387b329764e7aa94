# The DQN of Fig. 5 since issue 17, as `planner reproduce --figure fig5a|fig5b|fig5c` trains it:
# the demo preset (default plus DQfD on auto's plan in its deterministic budget: that plan's
# transitions in every gradient step with the large-margin loss, 1000 gradient steps on it first),
# its own length (100 environment steps per slot), 3 seeds. The acceptance runs of issue 17 on
# scenarios 5 and 3 (scenario 4's are the trials of `planner reproduce --figure fig5b`).
# Bound none: each trial solves its plan itself (solve_auto's deterministic budget, once per
# scenario in a worker process), so a scenario's trials start without waiting for every bound.
name: fig5-demo
scenarios: [paper-5-k0, paper-5-k1, paper-5-k2, paper-5-k3, paper-5-k4, paper-3-e1, paper-3-e2, paper-3-e4, paper-3-e8, paper-3-e16, paper-3-e32, paper-3-e64, paper-3-e128, paper-3-e256, paper-3-e512, paper-3-e1024]
seeds: 3
policies: [dqn]
bound: none
train:
  preset: demo
