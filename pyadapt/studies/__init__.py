"""Studies built on the simulator and the bindings: experiment files, the runner (serial or
Dask), the paper's reproduction, the lab study, gains, tuning, sweeps, fault and physical
campaigns, benchmarks and figures; commands holds their CLI entry points."""
