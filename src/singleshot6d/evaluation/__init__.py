"""Evaluation: one validation or test pass over a split (collect, gather across DDP ranks, summarise,
write the files)."""
