"""Shared plumbing: atomic artefacts and fingerprints, errors, devices, the command wrapper."""
