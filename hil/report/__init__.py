"""What a run's outputs say and show: the merged trace, metrics.json (analysis, metrics,
buslog, lyapunov), the figures, the MCAP and PlotJuggler exports (`hil export`) and the
live view (`hil live`, `--live`)."""
