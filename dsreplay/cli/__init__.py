"""The typer front end of dsreplay (thin: all work happens in the library)."""
