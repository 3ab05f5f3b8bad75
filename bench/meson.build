subdir('brdf')
subdir('render')
