"""Offline data: D4RL-layout files, Minari datasets and files made here, turned into transitions on the
device."""
