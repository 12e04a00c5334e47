# The planner (docs/method/planner.md): batched L-BFGS with a Newton polish; every key and its
# default in unpred.planning.planner.PlannerConfig (method: newton for damped Newton alone).
