//! Experiments: the paper's Section 5 and the emergency calibration protocols.
