"""The shipped scenarios, installed as package data ``hamron.shipped.scenarios`` (see
``hamron/shipped``). The names below are shipped and read-only; any other ``.json`` here is a
user's own (a source checkout used as a workspace saves into this folder)."""

SHIPPED = ("paper_default", "open_crossing", "corridor", "doorway", "dense_crowd", "office", "procedural")
