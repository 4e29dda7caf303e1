set terminal pngcairo size 1200,1000 noenhanced font 'Sans,11'
set output 'trajectories.png'
set contour base
set cntrparam levels 14
unset surface
set view map
set table 'contours.dat'
splot 'J.dat' using 1:2:3 with lines
unset table
unset contour
set surface
set multiplot layout 2,2 title 'Fig. 1: parameter paths over 20 iterations (lq, N = 10; background: J(eta, tau))'
set xlabel 'eta'
set ylabel 'tau'
set xrange [-2.2772439417419021:5.2855361342501439]
set yrange [0.01:2.8582948505539183]
set palette rgb 33,13,10
set key below horizontal samplen 2 title 'start (eta_0, tau_0):'
set title 'PGPE'
plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' notitle, 'trajectories-path-pgpe.dat' index 0 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#7b3294' title '(-1.6, 1)', 'trajectories-path-pgpe.dat' index 1 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#008837' title '(-0.8, 1)', 'trajectories-path-pgpe.dat' index 2 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#e66101' title '(-0.1, 1)'
set title 'PGPE_OB'
plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' notitle, 'trajectories-path-pgpe-ob.dat' index 0 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#7b3294' title '(-1.6, 1)', 'trajectories-path-pgpe-ob.dat' index 1 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#008837' title '(-0.8, 1)', 'trajectories-path-pgpe-ob.dat' index 2 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#e66101' title '(-0.1, 1)'
set title 'R-PGPE'
plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' notitle, 'trajectories-path-r-pgpe.dat' index 0 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#7b3294' title '(-1.6, 1)', 'trajectories-path-r-pgpe.dat' index 1 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#008837' title '(-0.8, 1)', 'trajectories-path-r-pgpe.dat' index 2 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#e66101' title '(-0.1, 1)'
set title 'R-PGPE_OB'
plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' notitle, 'trajectories-path-r-pgpe-ob.dat' index 0 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#7b3294' title '(-1.6, 1)', 'trajectories-path-r-pgpe-ob.dat' index 1 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#008837' title '(-0.8, 1)', 'trajectories-path-r-pgpe-ob.dat' index 2 with linespoints pt 7 ps 0.6 lw 2 lc rgb '#e66101' title '(-0.1, 1)'
unset multiplot
unset output
