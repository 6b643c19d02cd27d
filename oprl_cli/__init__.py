"""oprl: offline preference-based reward learning (OPRL, Shin, Dragan & Brown, TMLR 2023)."""

__version__ = "0.1.0"
