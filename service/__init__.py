"""The map service: persisted TGNG maps behind a REST API."""

__version__ = "0.1.0"
