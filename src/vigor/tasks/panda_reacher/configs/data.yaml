# The Panda Reacher's data layout (paper Table 1), shared by every method on it: 6 train contexts with
# 5 demonstrations each and 6 test contexts, the demonstrations as ProMP rollouts.
data:
  num_train_contexts: 6
  num_test_contexts: 6
  demos_per_context: 5
  demonstrations: promp
