"""Reports: the paper's tables filled from a run, training curves, rollouts, frames, a video."""
