"""The adapters: the simulator and its stages as the interfaces RL libraries take.

``envs`` (``UASSep-v0``, the Gymnasium vector env, the native batched TorchRL env),
``registration`` (Gymnasium's registry), ``pettingzoo`` / ``supersuit``, the Stable-Baselines3
adapters (``sb3``, ``sb3_agents``, ``sb3_batched``, ``sb3_policy``, ``sb3_zip``), ``rllib`` and
BenchMARL (``benchmarl``, ``benchmarl_env``), with what they share (``render``, ``scaling``,
``vector_layers``). Each is a converter at the edge: the dynamics, the stages' math and the
plan live below them (``uas_sep_env.simulator``, ``uas_sep_env.filters``, ``uas_sep_env.stages``);
the applications above them (``uas_sep_env.apps``). Importing this package imports none of them.
"""
