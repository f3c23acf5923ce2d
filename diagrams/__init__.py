"""scancell.diagrams"""
