"""rosbag2 (MCAP) recording of episodes: topic contract, writer, reader."""
