"""`arm-testbed score`: a versioned suite of tasks × conditions (suites/*.toml) run for a
controller and the shipped ones on the same seeds, reduced and ranked per cell
(:mod:`.suite` the data file, :mod:`.compute` the runs and the ranks, :mod:`.store` the
``--resume`` folder, :mod:`.render` JSON, Markdown and the figure)."""
