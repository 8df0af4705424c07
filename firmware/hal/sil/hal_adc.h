/* The SIL back end's hal_adc_wait is an ordinary function (hal/sil/hal.c). */
#ifndef HAL_ADC_H_
#define HAL_ADC_H_

#endif /* HAL_ADC_H_ */
