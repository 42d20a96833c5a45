"""LMI synthesis of the composite controller gains (Theorems 2 and 4) and the gain checker."""
