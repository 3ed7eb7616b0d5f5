# written by covplan: what this folder is
kind: report
format: 1
covplan: 0.1.0
