"""dsp library."""
