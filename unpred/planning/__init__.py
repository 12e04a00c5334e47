"""Planning: batched optimisers (L-BFGS, damped Newton) and the planner that maximises a
learned reward over every scenario's actions at once."""
