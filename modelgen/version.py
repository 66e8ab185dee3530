"""modelgen's version: stamped into every generated file's header (one place, imported by the
package and by the emitters without going through the package's __init__)."""

__version__ = "0.1.0"
