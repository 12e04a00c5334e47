# Planner (SPEC 7): maximise the learned reward over the actions of every scenario at once.
_target_: unpred.planning.planner.PlannerConfig
method: lbfgs              # lbfgs | newton (damped exact Newton, Hessian by autograd)
max_iter: 500              # L-BFGS iterations per scenario
polish_iter: 50            # Newton iterations for scenarios L-BFGS leaves short of grad_tol (0: off)
history: 10                # L-BFGS (s, y) pairs per scenario
grad_tol: 1.0e-6           # stop at |dR/du|_inf / max(1, |R|) <= grad_tol
line_search: strong_wolfe  # strong_wolfe | armijo
max_line_search: 25        # objective evaluations per line search
starts: [initial_speed]    # also: desired_speed, target_lane_speed (best reward kept)
chunk_size: 0              # scenarios per optimiser call; 0 = the whole split at once
