"""priboot: a data-driven driving expert from privileged BEV and human-style logs, on SUMO."""

__version__ = "0.1.0"
