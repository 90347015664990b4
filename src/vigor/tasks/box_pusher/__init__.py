"""Box Pusher (paper appendix C.3): a vertical rod pushes a heavy box on a table to a target pose."""
