"""One module per CLI command, each with main(args); their flags are in arm_testbed.flags."""
