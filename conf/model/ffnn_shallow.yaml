# Shallow Feed-Forward (docs/reference.md §5) and the ffnn family's defaults: ffnn_deep starts from
# this file and changes what it lists. FFNNConfig (models/registry.py) types the keys.
name: ffnn_shallow
hidden: [1024, 512, 256]
dropout: 0.5
dropout_after: [1]
