"""State estimator service (paper Section IV-G, ref. [14]): ATLAS_SENSORS in, ATLAS_STATE out."""
