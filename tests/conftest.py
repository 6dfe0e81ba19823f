import os
import sys

# Let tests import the NumPy reference that sits beside them.
sys.path.insert(0, os.path.dirname(__file__))
