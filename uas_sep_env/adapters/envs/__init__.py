"""Environment adapters over :class:`uas_sep_env.simulator.core.BatchedAirspace`."""
