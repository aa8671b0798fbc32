stages:
  simulate:
    cmd: python stages/simulate.py
    deps:
      - stages/simulate.py
      - pipeline/sim
      - dbc/kia_soul_ev.dbc
      - dbc/kia_soul_ev.yaml
    params:
      - simulate
    outs:
      - data/raw
