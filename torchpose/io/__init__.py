"""Input and output: video/frames reading, overlay writing, poses.json, atomic writes."""
