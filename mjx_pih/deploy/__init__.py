"""NumPy-only deployment: load an export, run PEARL's encoder/posterior/policy on a robot.

Nothing here imports jax, flax or mjx: a robot computer needs only numpy.
"""
