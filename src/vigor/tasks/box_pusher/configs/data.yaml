# The Box Pusher's data layout (paper Table 1), shared by every method on it: 6 train contexts with
# 3 demonstrations each and 6 test contexts, the demonstrations as ProMP rollouts.
data:
  num_train_contexts: 6  # the built-in dataset's 6 balanced demonstration contexts (24: --demos FILE)
  num_test_contexts: 6
  demos_per_context: 3
  demonstrations: promp
