"""Environment adapters over :class:`uas_sep_env.core.BatchedAirspace`."""
