"""Neural networks (torch). Importing this package does not import torch; import its modules."""
