set terminal pngcairo size 900,600 noenhanced font 'Sans,11'
set output 'lq.png'
set title 'Fig. 4: illustrative task (mean of 20 runs, bars: standard error)'
set xlabel 'iteration'
set ylabel 'test return'
set key bottom right
set grid
set style data yerrorlines
plot 'lq-curves.dat' index 0 using 1:2:3 title 'PGPE' lw 2 lc rgb '#2ca02c' pt 7 ps 0.5, \
     'lq-curves.dat' index 1 using 1:2:3 title 'PGPE_OB' lw 2 lc rgb '#1f77b4' pt 7 ps 0.5, \
     'lq-curves.dat' index 2 using 1:2:3 title 'R-PGPE' lw 2 lc rgb '#000000' pt 7 ps 0.5, \
     'lq-curves.dat' index 3 using 1:2:3 title 'R-PGPE_OB' lw 2 lc rgb '#d62728' pt 7 ps 0.5, \
     'lq-curves.dat' index 4 using 1:2:3 title 'R-PGPE (exact grad V)' lw 2 lc rgb '#000000' dt 2 pt 6, \
     'lq-curves.dat' index 5 using 1:2:3 title 'R-PGPE_OB (exact grad V)' lw 2 lc rgb '#d62728' dt 2 pt 6
