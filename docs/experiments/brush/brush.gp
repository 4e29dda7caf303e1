set terminal pngcairo size 900,600 noenhanced font 'Sans,11'
set output 'brush.png'
set title 'Fig. 7: sumi-e brush strokes (our reconstruction) (mean of 20 runs, bars: standard error)'
set xlabel 'iteration'
set ylabel 'test return'
set key bottom right
set grid
set style data yerrorlines
plot 'brush-curves.dat' index 0 using 1:2:3 title 'PGPE_OB' lw 2 lc rgb '#1f77b4' pt 7 ps 0.5, \
     'brush-curves.dat' index 1 using 1:2:3 title 'R-PGPE_OB' lw 2 lc rgb '#d62728' pt 7 ps 0.5, \
     'brush-curves.dat' index 2 using 1:2:3 title 'R-PGPE_OB (exact grad V)' lw 2 lc rgb '#d62728' dt 2 pt 6
