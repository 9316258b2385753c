"""The shipped checkpoints, installed as package data ``hamron.shipped.checkpoints`` (see
``hamron/shipped``). The names below are shipped and read-only; any other ``NAME/`` here is a
user's own (a source checkout used as a workspace exports into this folder)."""

SHIPPED = ("hamron_paper_default_3r", "hamron_generalist_3r")
