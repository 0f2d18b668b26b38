"""A plain PD on the model inversion: each axis asks v = ẍd − kp·ε − kd·ε̇ (ε = actual −
desired), the plant terms are cancelled, so ε̈ + kd·ε̇ + kp·ε = 0 on every axis.
Fly it: mavquad run --plugin examples/pd_controller.py --controller pd --takeoff 5"""

from mavquad.flightcore.controllers import ModelInversionController, PDLaw, pd_param_defs, register
from mavquad.flightcore.params import ParamDef

# axis: (kp [1/s²], kd [1/s]); ω = √kp, ζ = kd/(2√kp): attitude ω 10 rad/s, ζ 1
GAINS = {"ATT": (100.0, 20.0), "YAW": (13.0, 7.0), "Z": (1.7, 2.35), "POS": (2.2, 2.4)}


@register
class PdController(ModelInversionController):
    name, number = "pd", 10  # --controller pd, CTRL_TYPE = 10

    @classmethod
    def param_defs(cls) -> list[ParamDef]:  # PD_ATT_P, PD_ATT_D, ..., with units, ranges
        return pd_param_defs("PD", GAINS)

    def configure(self) -> None:  # read the gains (at start and whenever one changes)
        law = {axis: PDLaw.from_params(self.params, "PD", axis) for axis in GAINS}
        self.law_x = self.law_y = law["POS"]
        self.law_roll = self.law_pitch = law["ATT"]
        self.law_z, self.law_yaw = law["Z"], law["YAW"]
