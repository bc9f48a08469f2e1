"""skyseg-edge: the SkySeg collaborative UAV segmentation framework as a distributed edge runtime.

A leader UAV segments a low-definition wide view with SegFormer-B1, picks the patches that need
detail from the Transformer's own attention, and asks follower UAVs for high-definition
refinements (DeepLabv3+ / MobileNetV2) that it fuses into one high-resolution map. Every UAV is one
process; they talk over Eclipse Zenoh.
"""

__version__ = "0.1.0"
