"""What every stage uses and none owns: errors, safe file writing, seeded streams, progress bars,
signals and worker processes, devices and pinned CPU kernels, version records, the image batch check,
checkpoint files and the one training loop.

Nothing here knows a task, a source or the file layout; ``core`` imports no other package of
``myrmb_data``.
"""
