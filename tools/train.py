#!/usr/bin/env python3
"""Train the NSDP prior on synthquad: the command line of tools/nsdp_train (`--help`; docs/MODEL.md)."""

from nsdp_train.cli import main

if __name__ == "__main__":
    main()
