"""Identification of the drone's closed-loop response: from simulated step flights or a lab bag.

- :mod:`testbed.identification.model`: first-order fits from arrays (tum_ardrone's model);
- :mod:`testbed.identification.stepflight`: the doublet flights of ``testbed identify``;
- :mod:`testbed.identification.fit`: the same fit on a recorded bag (``testbed fit``).
"""
