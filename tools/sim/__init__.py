"""Closed-loop simulation: quadrotor, depth camera, scenarios, lockstep episodes, batches."""
