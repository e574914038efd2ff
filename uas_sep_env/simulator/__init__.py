"""The batched simulator and its compiled kernels.

* :mod:`~uas_sep_env.simulator.core`: :class:`BatchedAirspace`, the ``(B, N)`` airspace
  every env adapter steps (also exported as ``uas_sep_env.BatchedAirspace``);
  :mod:`~uas_sep_env.simulator.dynamics` (speed-controlled motion along the routes) and
  :mod:`~uas_sep_env.simulator.schedule` (spawn schedules);
* :mod:`~uas_sep_env.simulator.sensing` (Remote ID sensing, the one pass that writes the
  observation rows) and :mod:`~uas_sep_env.simulator.safety` (separation and NMAC
  accounting);
* the stage forms the sensing pass runs (:mod:`~uas_sep_env.simulator.planned_sensing`,
  :mod:`~uas_sep_env.simulator.sensing_threat`, :mod:`~uas_sep_env.simulator.sensing_filter`);
* the compiled kernels, one scalar definition per formula (``*_kernel``: motion, outcome,
  safety, sensing, the worst case, the per-aircraft errors, the SplitMix64 draws) and the
  host-side buffers they write into (:mod:`~uas_sep_env.simulator.host_state`,
  :mod:`~uas_sep_env.simulator.buffers`).

Nothing is imported here: ``import uas_sep_env.simulator.core`` loads what it needs.
"""
