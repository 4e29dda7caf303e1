set terminal pngcairo size 1000,650 noenhanced font 'Sans,11'
set output 'mountain-car.png'
set title 'head-to-head: mountain car (mean of 117 runs, shaded: mean ± 1 standard error)'
set xlabel 'iteration'
set ylabel 'test return'
set key below horizontal maxcols 2
set grid
set style fill transparent solid 0.18 noborder
plot 'mountain-car-curves.dat' index 0 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#2ca02c' notitle, \
     'mountain-car-curves.dat' index 1 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#1f77b4' notitle, \
     'mountain-car-curves.dat' index 2 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#d62728' notitle, \
     'mountain-car-curves.dat' index 3 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#d62728' notitle, \
     'mountain-car-curves.dat' index 4 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#9467bd' notitle, \
     'mountain-car-curves.dat' index 5 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#ff7f0e' notitle, \
     'mountain-car-curves.dat' index 6 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#8c564b' notitle, \
     'mountain-car-curves.dat' index 7 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#17becf' notitle, \
     'mountain-car-curves.dat' index 8 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#e377c2' notitle, \
     'mountain-car-curves.dat' index 9 using 1:($3-$4):($3+$4) with filledcurves lc rgb '#e377c2' notitle, \
     'mountain-car-curves.dat' index 0 using 1:3 with lines title 'PGPE' lw 2 lc rgb '#2ca02c', \
     'mountain-car-curves.dat' index 1 using 1:3 with lines title 'PGPE_OB' lw 2 lc rgb '#1f77b4', \
     'mountain-car-curves.dat' index 2 using 1:3 with lines title 'R-PGPE_OB' lw 2 lc rgb '#d62728', \
     'mountain-car-curves.dat' index 3 using 1:3 with lines title 'R-PGPE_OB (exact grad V)' lw 2 lc rgb '#d62728' dt 2, \
     'mountain-car-curves.dat' index 4 using 1:3 with lines title 'field (SyS+ClipUp+ranks)' lw 2 lc rgb '#9467bd', \
     'mountain-car-curves.dat' index 5 using 1:3 with lines title 'field without ranks' lw 2 lc rgb '#ff7f0e', \
     'mountain-car-curves.dat' index 6 using 1:3 with lines title 'field with the normalized step' lw 2 lc rgb '#8c564b', \
     'mountain-car-curves.dat' index 7 using 1:3 with lines title 'field with the PGPE_OB estimator' lw 2 lc rgb '#17becf', \
     'mountain-car-curves.dat' index 8 using 1:3 with lines title 'field with the R-PGPE_OB estimator' lw 2 lc rgb '#e377c2', \
     'mountain-car-curves.dat' index 9 using 1:3 with lines title 'field with the R-PGPE_OB estimator, lambda x100' lw 2 lc rgb '#e377c2' dt 2
unset output
