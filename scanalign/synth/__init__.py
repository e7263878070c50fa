"""Synthetic training and evaluation data: procedural objects rendered by ray casting
into pair scenes (with exact flows) and turntable sequences, in the FORMAT.md layout."""

from scanalign.synth.dataset import render_dataset
from scanalign.synth.objects import LIBRARY, ObjectSpec, library_objects
from scanalign.synth.pair import render_pair
from scanalign.synth.render import Realism
from scanalign.synth.sampling import PairOptions
from scanalign.synth.sequence import render_sequence

__all__ = ["LIBRARY", "ObjectSpec", "PairOptions", "Realism", "library_objects",
           "render_dataset", "render_pair", "render_sequence"]
