"""scancell.planning"""
