"""What people read: the paper's tables, figures, reports/README.md, `n2c report diff`, drive plots."""
