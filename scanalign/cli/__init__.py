"""The command line: thin typer commands; the only place that imports rich."""
