"""Rebuild the PLAS appendix's Figures 6-9 and Tables 2-5 from the files runs write (docs/OUTPUTS.md)."""
