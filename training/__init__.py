"""Offline training: recorded sessions -> dataset -> vehicle-state classes -> costs -> ONNX models.

The learning core of RCA as a plain package (no Zenoh); ``rca dataset`` and
``rca train`` are its command lines.  Needs the ``train`` extra (torch, scikit-learn,
scipy, matplotlib).
"""
