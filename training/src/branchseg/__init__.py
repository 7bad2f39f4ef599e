"""Training side of branchfilter: the segmentation network of the paper (section 2.2).

DDRNet-23-slim and the GCBlock/SSPPM/BOM improvements, trained in PyTorch and exported to ONNX
for :class:`branchfilter.Pipeline`. Run ``python -m branchseg --help`` for the commands.
"""

__version__ = "0.1.0"
