"""servoplan: Lazy PRM planning and eye-in-hand IBVS for industrial arms."""

__version__ = "0.1.0"
