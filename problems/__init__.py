"""Problem files: each module defines ``problem(**params) -> codesign.Problem``.

The command line accepts a module name here (``planar``) or a path to any file that
defines such a function.
"""
