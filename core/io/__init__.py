"""Files in and out: scans and clouds, AMASS motions and their frames, code files and JSON."""
