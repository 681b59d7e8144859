"""Offline tools: the demo, lockstep runs, analysis and plots, the bound, tuning, sweeps,
studies, benchmarks and bus recording. Nothing that runs in the car imports this package."""
