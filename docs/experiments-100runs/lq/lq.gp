set terminal pngcairo size 900,600 noenhanced font 'Sans,11'
set output 'lq.png'
set title 'Fig. 4: illustrative task (mean of 100 runs, shaded: mean ± 1 standard error)'
set xlabel 'iteration'
set ylabel 'test return'
set key below horizontal
set grid
set style fill transparent solid 0.18 noborder
plot 'lq-curves.dat' index 0 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#2ca02c' notitle, \
     'lq-curves.dat' index 1 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#1f77b4' notitle, \
     'lq-curves.dat' index 2 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#000000' notitle, \
     'lq-curves.dat' index 3 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#d62728' notitle, \
     'lq-curves.dat' index 4 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#000000' notitle, \
     'lq-curves.dat' index 5 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#d62728' notitle, \
     'lq-curves.dat' index 0 using 1:3 with lines title 'PGPE' lw 2 lc rgb '#2ca02c', \
     'lq-curves.dat' index 1 using 1:3 with lines title 'PGPE_OB' lw 2 lc rgb '#1f77b4', \
     'lq-curves.dat' index 2 using 1:3 with lines title 'R-PGPE' lw 2 lc rgb '#000000', \
     'lq-curves.dat' index 3 using 1:3 with lines title 'R-PGPE_OB' lw 2 lc rgb '#d62728', \
     'lq-curves.dat' index 4 using 1:3 with lines title 'R-PGPE (exact grad V)' lw 2 lc rgb '#000000' dt 2, \
     'lq-curves.dat' index 5 using 1:3 with lines title 'R-PGPE_OB (exact grad V)' lw 2 lc rgb '#d62728' dt 2
unset output
