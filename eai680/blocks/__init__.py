"""Software models of the EAI 680 elements (see elements.KINDS)."""
from .elements import KINDS

__all__ = ["KINDS"]
