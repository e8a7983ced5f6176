"""The DVC stage scripts (``python stages/<name>.py``): thin entry points over the library (docs/architecture.md).

A package only so the import contracts (.importlinter) see them; DVC runs each file as a script.
"""
