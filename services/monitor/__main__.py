"""python -m services.monitor --lcm-url URL [--period-s 1.0] [--out timing.json] [--from-log LOG]"""
from services.monitor.node import main

main()
