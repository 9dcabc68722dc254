"""PhyGile: text to physically executable whole-body motion for the Unitree G1."""

__version__ = "0.1.0"
