subdir('brdf')
subdir('render')
subdir('daemon')
subdir('tradeoff')
