"""The lane-change reward: unicycle rollout, the seven features, the linear reward, and their
exact gradients and Hessians in the actions."""
