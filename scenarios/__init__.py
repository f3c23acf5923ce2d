"""The scenario files, shipped as package data (found through scancell.resources)."""
