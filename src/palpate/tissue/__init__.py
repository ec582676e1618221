"""Measurement models of tissue stiffness behind one :class:`Tissue` protocol."""

from palpate.tissue.model import SigmoidTissue, Tissue

__all__ = ["Tissue", "SigmoidTissue"]
