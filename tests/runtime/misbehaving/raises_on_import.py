"""A controller module that raises when imported."""

raise RuntimeError("this module cannot be imported")
