"""Training algorithms beside rsl-rl's (plugged into its runners by class name)."""
