"""GAIL (Ho & Ermon, 2016) baseline: its online loop needs the simulator, so it lives here (networks in training/)."""
