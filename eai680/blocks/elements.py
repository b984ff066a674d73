"""The registry of EAI 680 element kinds: keyword -> kind class. Explicit, no folder
scanning. Each kind is one module of this package and owns its behaviour (kind.py
lists what a kind answers)."""
from __future__ import annotations

from .absvalue import AbsValue
from .comparator import Comparator
from .deadzone import DeadZone
from .fngen import FunctionGen
from .highgain import HighGain
from .integrator import Integrator
from .multiplier import Multiplier
from .pot import Pot
from .summer import Summer
from .switch import Switch

KINDS = {k.keyword: k for k in (Pot, Summer, Integrator, HighGain, Multiplier, AbsValue,
                                 DeadZone, FunctionGen, Comparator, Switch)}

__all__ = ["KINDS"]
