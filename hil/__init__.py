"""hil: bus setup, UML sandbox, runner, metrics, oracle, plots and reports."""
