"""The experiments: the paper's reproduction, the study engine and its studies, the benchmark."""
