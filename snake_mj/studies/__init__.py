"""Engine-agnostic studies: one entry per engine, sweeps with their results store and executor,
the engine comparison and the characteristic frequencies."""
