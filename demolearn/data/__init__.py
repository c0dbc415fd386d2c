"""robomimic-layout HDF5 files: writing, validated reading, filter keys, in-memory sampling."""
