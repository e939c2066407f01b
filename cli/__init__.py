"""The ``ncs`` command-line application."""
