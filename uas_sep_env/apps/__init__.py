"""The applications built on the package: the command line (``cli``, ``uas-sep``), evaluation
and the leaderboard (``evaluation``), PPO training (``training``), the paper's sweeps and the
studies (``experiments``), the demo (``demo``) and the encounter animation (``animation``).
They use the adapters (``uas_sep_env.adapters``) and the baselines; nothing below imports
them. Importing this package imports none of them.
"""
