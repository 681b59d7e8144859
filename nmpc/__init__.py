"""Road-preview NMPC of the rear-drive powertrain (Stano et al. 2024, Sections 3 and 6.2)."""
