//! Segmentation and detection metrics: DSC/IoU (and the starred variants), Matthews, precision/recall, COCO AP.
