"""The embedded synthetic cable-routing world."""

from myrmb_data.sources.synthetic.world import SyntheticSource

__all__ = ["SyntheticSource"]
