//! swarm-sim (being written)
