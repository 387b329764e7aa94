# The demo preset with the best known plan as its demonstration instead of auto's in its
# deterministic budget, where that one is weak (paper-4-tau60..100 and paper-5-k4: auto's 310,
# 386, 546.67, ... against 295.67, 349.67, 463.67, ...). The plans: benchmarks/results/best_plans.json
# (issue 11b: auto with wall-time budgets, seeded by the shipped DQN, and local search), read
# relative to where the sweep runs (the repository root). 3 seeds, bound none.
name: fig5-demo-best
scenarios: [paper-4-tau60, paper-4-tau70, paper-4-tau80, paper-4-tau90, paper-4-tau100, paper-5-k4]
seeds: 3
policies: [dqn]
bound: none
train:
  preset: demo
  grid:
    demo: [benchmarks/results/best_plans.json]
