"""The log: MCAP writer and logger, reader (logread), scan, recover, and the review core."""
