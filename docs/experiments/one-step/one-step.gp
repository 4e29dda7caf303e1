set terminal pngcairo size 900,650 noenhanced font 'Sans,11'
set output 'one-step-arrows.png'
set contour base
set cntrparam levels 14
unset surface
set view map
set table 'contours.dat'
splot 'J.dat' using 1:2:3 with lines
unset table
unset contour
set surface
set title 'Fig. 2: one update from rho_0 (first 5 of 100 runs per start; background J(eta, tau))'
set xlabel 'eta'
set ylabel 'tau'
set xrange [-2:0.3]
set yrange [0.01:1]
set palette rgb 33,13,10
set key outside
plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' notitle, 'one-step-arrows.dat' index 0 using 1:2:3:4 with vectors head filled lw 2 lc rgb '#2ca02c' title 'PGPE', 'one-step-arrows.dat' index 1 using 1:2:3:4 with vectors head filled lw 2 lc rgb '#1f77b4' title 'PGPE_OB', 'one-step-arrows.dat' index 2 using 1:2:3:4 with vectors head filled lw 2 lc rgb '#000000' title 'R-PGPE', 'one-step-arrows.dat' index 3 using 1:2:3:4 with vectors head filled lw 2 lc rgb '#d62728' title 'R-PGPE_OB'
set terminal pngcairo size 1100,500 noenhanced font 'Sans,11'
set output 'one-step.png'
unset xrange
unset yrange
set key below horizontal
set multiplot layout 1,2 title 'Fig. 3: J(rho_1) and V(rho_1) from 100 fresh samples, mean of 100 runs (bars: standard error)'
set xtics ('(-1.6, 0.5)' 1, '(-0.8, 0.5)' 2, '(-0.1, 0.5)' 3)
set xrange [0.5:3.5]
set xlabel 'rho_0'
set grid
set title 'J(rho_1)'
set ylabel 'J(rho_1)'
plot 'one-step-bars.dat' index 0 using ($1+-0.14999999999999999):2:3 with yerrorbars pt 7 lw 2 lc rgb '#2ca02c' title 'PGPE', 'one-step-bars.dat' index 1 using ($1+-0.049999999999999989):2:3 with yerrorbars pt 7 lw 2 lc rgb '#1f77b4' title 'PGPE_OB', 'one-step-bars.dat' index 2 using ($1+0.050000000000000017):2:3 with yerrorbars pt 7 lw 2 lc rgb '#000000' title 'R-PGPE', 'one-step-bars.dat' index 3 using ($1+0.15000000000000005):2:3 with yerrorbars pt 7 lw 2 lc rgb '#d62728' title 'R-PGPE_OB'
set title 'V(rho_1)'
set ylabel 'V(rho_1) (log scale)'
set logscale y
plot 'one-step-bars.dat' index 0 using ($1+-0.14999999999999999):4:5 with yerrorbars pt 7 lw 2 lc rgb '#2ca02c' title 'PGPE', 'one-step-bars.dat' index 1 using ($1+-0.049999999999999989):4:5 with yerrorbars pt 7 lw 2 lc rgb '#1f77b4' title 'PGPE_OB', 'one-step-bars.dat' index 2 using ($1+0.050000000000000017):4:5 with yerrorbars pt 7 lw 2 lc rgb '#000000' title 'R-PGPE', 'one-step-bars.dat' index 3 using ($1+0.15000000000000005):4:5 with yerrorbars pt 7 lw 2 lc rgb '#d62728' title 'R-PGPE_OB'
unset multiplot
unset output
