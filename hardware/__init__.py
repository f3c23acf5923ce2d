"""scancell.hardware"""
