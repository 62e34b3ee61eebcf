"""What people use pitchloop through: the CLI, the closed-loop runner, metrics, plots."""
