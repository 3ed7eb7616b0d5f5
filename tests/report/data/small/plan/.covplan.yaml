# written by covplan: what this folder is
kind: plan
format: 1
covplan: 0.1.0
