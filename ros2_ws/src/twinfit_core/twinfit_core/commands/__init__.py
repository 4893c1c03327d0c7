"""Subcommands of the ``twinfit`` CLI, one module each (see ``twinfit_core.cli``)."""
