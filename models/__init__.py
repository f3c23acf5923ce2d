"""scancell.models: cell geometry numbers, URDF models and the plant loader."""
