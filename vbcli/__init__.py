"""vbeam: vision-guided beamforming for robot audition."""

__version__ = "0.1.0"
