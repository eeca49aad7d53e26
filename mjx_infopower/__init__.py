"""mjx_infopower: InfoPower (ICLR 2022) in JAX + MuJoCo XLA.

Parts, in the order data flows: envs -> render -> distractors -> agents -> train.
See docs/INTERFACES.md for the contract between them.
"""

__version__ = "0.1.0"
