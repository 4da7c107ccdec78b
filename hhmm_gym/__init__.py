"""hhmm-gym: incremental hierarchical HMMs that learn human behaviour by watching it."""

__version__ = "0.1.0"
