"""Everything a run leaves behind: summary, resolved config, time series, VTK, figures."""
