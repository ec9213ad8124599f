"""Map model shared by all datasets: lane segments, their graph and a spatial index."""
