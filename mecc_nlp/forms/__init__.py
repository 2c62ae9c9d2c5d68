"""Problem transforms with a gain inverse: sampling, compensators, the H2 form, python-control models."""
