"""One build of the step: which update law is compiled in, which observer
variant, which real type. The three are chosen at build time (one function
per variant, as CMSIS-DSP does), never switched per sample."""

from dataclasses import dataclass

from wmrslip.program.step import LAWS, OBSERVERS

REALS = ("double", "float")


@dataclass(frozen=True)
class Variant:
    """A build of the step: `law` of LAWS (fixed, derived, composite,
    paper_printed), `observer` of OBSERVERS (plain, bias), `real` of REALS."""

    law: str = "composite"
    observer: str = "plain"
    real: str = "double"

    def __post_init__(self):
        for name, value, allowed in (("law", self.law, LAWS),
                                     ("observer", self.observer, OBSERVERS),
                                     ("real", self.real, REALS)):
            if value not in allowed:
                raise ValueError(f"Variant.{name}: {value!r} is not one of "
                                 f"{', '.join(allowed)}")

    @classmethod
    def of(cls, gains, real: str = "double") -> "Variant":
        """The build a gains file names (its law and observer variant)."""
        return cls(gains.law, gains.variant, real)
