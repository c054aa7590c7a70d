"""Training of the MeshFormer network (issue 4): losses, differentiable surface rendering, the
trainer (single process or torchrun / DDP), evaluation, plots and the CLI subcommands."""
