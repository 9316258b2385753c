"""The sandbox's landing page, installed as package data (``hamron_app.static``)."""
