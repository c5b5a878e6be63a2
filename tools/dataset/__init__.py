"""The training dataset: labeller g(I, a) and samplers, HDF5 file, generate/info/preview CLI."""
