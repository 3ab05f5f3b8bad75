# bench/tradeoff: the measuring program behind bench/report (issue 9)
