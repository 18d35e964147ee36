"""rosbag2 tools: EndoNeRF -> bag conversion, playing bags into the graph, recording topics."""
