"""A training run's life: its loop, resume, checkpoints, export, provenance, how it is put
together on one device, several or several seeds, and brax's trainers."""
