"""The inspection video: segment writers (robot H.264, simulation WebP) and the frame index.

``index`` reads and writes ``video/index.csv`` and answers where a frame was taken and
which frames show a place; ``writer`` records; ``ductd.tasks.camera`` runs a writer in
the daemon.
"""
