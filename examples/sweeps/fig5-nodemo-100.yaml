# The same learner at the same budget as examples/sweeps/fig5-demo.yaml without the demonstration
# (default preset, 100 environment steps per slot, seed 0): what the demonstration is worth.
# bound none: nothing is solved, the trials only train and play their greedy policy.
name: fig5-nodemo-100
scenarios: [paper-3-e1, paper-3-e2, paper-3-e4, paper-3-e8, paper-3-e16, paper-5-k0, paper-5-k1, paper-5-k2, paper-5-k3, paper-4-tau20, paper-4-tau30, paper-4-tau40, paper-4-tau50]
seeds: 1
policies: [dqn]
bound: none
train:
  preset: default
  steps_per_slot: 100
