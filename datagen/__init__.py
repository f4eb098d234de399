"""Dataset generation: batch jobs, workers, shards and rosbag export."""
