"""Ground-station tools for quadsto-sitl: `quadsto-gcs` subcommands and the pytest plugin."""
