"""Pictures of the ring for people to watch: one frame (``ring``) and a replay of an eval's
stored trajectories (``replay``).

Nothing here simulates or changes a number: it is in no code-version component, and a change
here never changes an artifact id. ``ring`` imports only numpy and Pillow (and matplotlib's
colormap), so ``RingEnv.render`` stays light.
"""
