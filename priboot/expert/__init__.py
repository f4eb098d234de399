"""The behaviour-cloning expert: samples from logs, the network, its controllers, training."""
