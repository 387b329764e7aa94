# The paper's scenario 4 (Fig. 5b): G against the horizon tau = 10, 20, .., 100, three seeds.
# Run it with `planner sweep examples/sweeps/paper-4.yaml`, then
# `planner sweep --report sweeps/scenario-4` for the table and sweeps/scenario-4/report-paper-4.png.
name: scenario-4
scenarios: [paper-4-*]
seeds: 3
policies: [dqn, distance, random]
episodes: {random: 1000}   # the paper's average over 1000 random walks
bound: auto                # the auto search on a fixed state budget (exact where it proves the optimum)
train:
  preset: default
  steps_per_slot: 3000     # 30k steps at tau = 10 .. 300k at tau = 100; the preset's own is 10000
