# The DQN of Fig. 5 (the trials of `planner reproduce --figure fig5a|fig5b|fig5c`: default preset,
# 3000 steps per slot, seed 0) for the instances of scenarios 3-5, those where it beats the beam
# first; the shipped models planner/models/paper-[345]-*.pt were copied from these trials. Bound
# none: the bound only stops training at a proven optimum, the checkpoint is the best greedy policy.
name: fig5-dqn
scenarios: [paper-3-e64, paper-3-e128, paper-4-tau70, paper-4-tau80, paper-4-tau90, paper-5-k4, paper-4-tau60, paper-4-tau50, paper-4-tau40, paper-4-tau30, paper-4-tau20, paper-4-tau10, paper-5-k0, paper-5-k1, paper-5-k2, paper-5-k3, paper-3-e16, paper-3-e32, paper-3-e256, paper-3-e512, paper-3-e1024, paper-3-e1, paper-3-e2, paper-3-e4, paper-3-e8]
seeds: 1
policies: [dqn]
bound: none
train:
  preset: default
  steps_per_slot: 3000
