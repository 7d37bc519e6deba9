"""Runtime helpers every stage shares: logging, progress bars, the data folder layout.

Nothing here knows about table tennis; stages import it so that every command-line
entry logs, reports progress and lays out its outputs the same way.
"""
