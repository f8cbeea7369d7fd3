"""The command line (``python -m jaxaffine``): what a user runs on their own files.

* `.demo` — ``python -m jaxaffine demo``: every solver on built-in synthetic data;
* `.resect` — ``python -m jaxaffine resect``: planar resection of CSV / JSON files.

Imports the public API and the shared core (the model table).
"""
